# GITSR+ minus one component at a time, 3 seeds each, on the held-out episodes of experiments/plus.yaml
# (whose 5 seeds are the full recipe's rows): the three components the sweep of docs/results.md §4 found
# to matter. The others (3-step returns, prioritized replay, dueling head, double DQN, gamma) have only that
# sweep's single-seed runs: there was no machine time for more.
#   gitsr experiment --config experiments/plus_ablation.yaml && gitsr report runs/experiments/plus_ablation
name: plus_ablation
recipes: [experiments/plus_ablation/gitsr_plus_no_masking.yaml, experiments/plus_ablation/gitsr_plus_no_per_cav.yaml,
          experiments/plus_ablation/gitsr_plus_no_success.yaml]
seeds: [0, 1, 2]
overrides: {}
eval_episodes: 100
eval_seed: 7000
eval_env_kwargs: {w_success: 0.0}
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
