# Issue 17: recipes/driver.yaml v2 (docs/results.md §7.7) with w_success: 1000 and the learner's reward_scale: 0.1,
# on the off-ramp task. w_success: 1000 removes the task reward's waiting optimum (R_intention's up to 750), but its
# seed 0 learned slowly: TD errors of hundreds sit far in the Huber loss's linear part. reward_scale 0.1 puts the
# Q-values back on v2's scale; the optimal policy is that of w_success: 1000. Training seeds 0 and 1; VALIDATION episodes.
#   gitsr experiment --config experiments/driver2_success1000_scaled_offramp.yaml
name: driver2_success1000_scaled_offramp
recipes: [driver]
seeds: [0, 1]
overrides: {data.env_kwargs.w_success: 1000.0, model.reward_scale: 0.1}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
