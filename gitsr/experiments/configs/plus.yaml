# GITSR+ (recipes/gitsr_plus.yaml) on 5 training seeds, each evaluated greedily on 100 held-out episodes
# (seeds 7000-7099), with the reference policies on the same episodes.
#   gitsr experiment --config experiments/plus.yaml && gitsr report runs/experiments/plus --output docs/results/plus
name: plus
recipes: [gitsr_plus]
seeds: [0, 1, 2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 7000
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
# scored under the paper's reward (the references' too): the success term is for training only
eval_env_kwargs: {w_success: 0.0}
