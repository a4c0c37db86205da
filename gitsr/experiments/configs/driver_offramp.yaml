# Issue 17: recipes/driver.yaml on the offramp task, 5 training seeds, 1000 episodes,
# evaluated (last.ckpt) on 100 VALIDATION episodes (seeds 5000-5099) with the shield, under the task's own
# reward. The test range (7000-7099) is evaluated once, afterwards, from the trials' checkpoints (docs/results.md §7).
#   gitsr experiment --config experiments/driver_offramp.yaml
name: driver_offramp
recipes: [driver]
seeds: [0, 1, 2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
