# Issue 17: recipes/driver.yaml v2 (docs/results.md §7.7) with w_success: 1000 and the learner's reward_scale: 0.1,
# on the merge task, with the same weights as driver2_success1000_scaled_offramp: w_success is every task's term.
# There it removes the off-ramp reward's waiting optimum (R_intention's up to 750); reward_scale 0.1 keeps the
# Q-values on v2's scale. Training seeds 0 and 1, seed for seed with driver2_merge; 100 VALIDATION episodes.
#   gitsr experiment --config experiments/driver2_success1000_scaled_merge.yaml
name: driver2_success1000_scaled_merge
recipes: [driver]
seeds: [0, 1]
overrides: {data.env_id: gitsr/HighwayMerge-v0, data.env_kwargs.w_success: 1000.0, model.reward_scale: 0.1}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
