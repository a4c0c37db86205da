# Issue 17: recipes/driver.yaml with w_success 1000 instead of 100 (every task's success term, the same weight on
# both tasks). At gamma 0.98 the off-ramp task's R_intention (w_intention 15 a step, in lane 0 just before the
# exit) is worth up to 15 / (1 - 0.98) = 750 to a CAV that waits there forever, more than the 100 of leaving; a
# CAV leaves at once where (1 - gamma) * w_success > w_intention, i.e. w_success > 750 (docs/results.md §7.2).
# Training seed 0, 1000 episodes, 100 VALIDATION episodes (seeds 5000-5099), seed for seed with driver_merge.
#   gitsr experiment --config experiments/driver_success1000_merge.yaml
name: driver_success1000_merge
recipes: [driver]
seeds: [0]
overrides: {data.env_id: gitsr/HighwayMerge-v0, data.env_kwargs.w_success: 1000.0}
eval_episodes: 100
eval_seed: 5000
references: []
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
