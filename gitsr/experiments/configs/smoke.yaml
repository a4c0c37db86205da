# The smallest grid worth running: what the tests exercise (with their own root folder), and a
# check of a set-up in about a minute on a 2-core CPU:
#   gitsr experiment --config experiments/smoke.yaml && gitsr report runs/experiments/smoke
name: smoke
recipes: [gitsr, madqn]
seeds: [0]
overrides:
  trainer.max_epochs: 3
  data.warmup_steps: 200
  data.buffer_size: 5000
  data.epsilon_decay_steps: 300
eval_episodes: 3
eval_seed: 0
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
