# Issue 17: recipes/driver.yaml v2 (docs/results.md §7.7) with w_success: 1000, on the merge task. On the
# off-ramp task v2's seed 0 collapsed into waiting before the exit (R_intention pays up to 15 / (1 - 0.98) = 750
# for it, more than w_success: 100 pays for leaving); at 1000, leaving pays more. w_success is every task's term,
# so the same weight goes here. Training seed 0, seed for seed with driver2_merge; 100 VALIDATION episodes.
#   gitsr experiment --config experiments/driver2_success1000_merge.yaml
name: driver2_success1000_merge
recipes: [driver]
seeds: [0]
overrides: {data.env_id: gitsr/HighwayMerge-v0, data.env_kwargs.w_success: 1000.0}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
