# A small grid that finishes on a 2-core CPU in under 10 minutes (the tests run a smaller one):
#   gitsr experiment --config experiments/smoke.yaml && gitsr report runs/experiments/smoke
name: smoke
recipes: [gitsr, madqn, madqn_transformer, gitsr_scenecentric]
seeds: [0, 1]
overrides:
  trainer.max_epochs: 40
  data.warmup_steps: 1000
  data.buffer_size: 50000
  data.epsilon_decay_steps: 1500
eval_episodes: 10
eval_seed: 0
references: [random, sumo]
cpus_per_trial: 1
max_retries: 1
