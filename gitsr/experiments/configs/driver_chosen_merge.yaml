# Issue 17: recipes/driver.yaml with the replay storing the actions the policy CHOSE, the shield counted as part of
# the env (data.store_executed: false), against driver.yaml's executed actions. The failure analysis of
# driver_offramp (docs/results.md §7.2) found the CAVs that miss their exit choosing lane changes the shield
# refuses over and over: with the executed actions stored, Q(s, refused change) is never trained in those states.
# 5 training seeds, 1000 episodes, 100 VALIDATION episodes (seeds 5000-5099), seed for seed with driver_merge;
# held-out curves: 20 validation episodes (seeds 5000-5019) every 100 training episodes (validation.jsonl).
#   gitsr experiment --config experiments/driver_chosen_merge.yaml
name: driver_chosen_merge
recipes: [driver]
seeds: [0, 1, 2, 3, 4]
overrides: {data.store_executed: false, data.env_id: gitsr/HighwayMerge-v0}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
