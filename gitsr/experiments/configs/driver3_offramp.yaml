# Issue 17: recipes/driver.yaml v3 (docs/results.md §7.7: v2 with w_success 1000 and reward_scale 0.1) on the
# offramp task, 5 training seeds of 1000 episodes, evaluated (last.ckpt) on 100 VALIDATION episodes (seeds
# 5000-5099) under the task's own reward; held-out curves: 20 validation episodes (seeds 5000-5019) every 100
# training episodes (validation.jsonl). Training seeds 0 and 1 of v3 ran as
# experiments/driver2_success1000_scaled_offramp.yaml (v2 with the two overrides that v3 made its defaults: the same
# resolved configuration, `gitsr fit --print_config` identical), so this experiment trains seeds 2-4 and the report
# takes the five together (scripts/evaluate_settings.py with both folders). The test range (7000-7099) is
# evaluated once, afterwards, from the trials' checkpoints.
# It ran at commit b0e2c85, where recipes/driver.yaml was v3; driver.yaml is v4 since (MADQN's branches, §7.9) and v6 since §7.11,
# so check that commit out to re-run it as it ran (v3 today: base driver_v4, take the branches of recipes/gitsr.yaml).
#   gitsr experiment --config experiments/driver3_offramp.yaml
name: driver3_offramp
recipes: [driver]
seeds: [2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
