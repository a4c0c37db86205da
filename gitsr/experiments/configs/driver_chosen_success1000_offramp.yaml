# Issue 17: driver_chosen (the replay stores the actions the policy chose) with w_success 1000 instead of 100, the
# two single-seed leads of docs/results.md §7.3 together. w_success is every task's success term, the same weight
# on both tasks; above w_intention / (1 - gamma) = 750 the off-ramp task no longer pays more for waiting before
# the exit than for leaving. 5 training seeds, 1000 episodes, 100 VALIDATION episodes (seeds 5000-5099), held-out
# curves as driver_chosen_offramp.
#   gitsr experiment --config experiments/driver_chosen_success1000_offramp.yaml
name: driver_chosen_success1000_offramp
recipes: [driver]
seeds: [0, 1, 2, 3, 4]
overrides: {data.store_executed: false, data.env_kwargs.w_success: 1000.0}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
