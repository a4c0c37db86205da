# Issue 17: recipes/driver.yaml as changed in docs/results.md §7.7 (the route mask, the shield's rule 2c for HDVs
# ahead only, the chosen actions stored) on the offramp task, 5 training seeds of 1000 episodes, evaluated
# (last.ckpt) on 100 VALIDATION episodes (seeds 5000-5099) under the task's own reward; held-out curves: 20
# validation episodes (seeds 5000-5019) every 100 training episodes (validation.jsonl). The test range
# (7000-7099) is evaluated once, afterwards, from the trials' checkpoints (scripts/evaluate_settings.py).
#   gitsr experiment --config experiments/driver2_offramp.yaml
name: driver2_offramp
recipes: [driver]
seeds: [0, 1, 2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
