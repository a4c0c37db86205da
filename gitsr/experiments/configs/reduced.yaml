# The reduced grid behind docs/results.md: the paper's 7 methods x 2 seeds, 300 episodes each with
# the quick recipe's schedule (2000 warm-up steps, epsilon decay over 6000), vs 3000 episodes x 3 seeds.
#   gitsr experiment --config experiments/reduced.yaml && gitsr report runs/experiments/reduced --output docs
name: reduced
recipes: [gitsr, madqn_transformer, madqn, madqn_scene,
          gitsr_scenecentric, madqn_transformer_scenecentric, madqn_scene_scenecentric]
seeds: [0, 1]
overrides:
  trainer.max_epochs: 300
  data.warmup_steps: 2000
  data.buffer_size: 100000
  data.epsilon_decay_steps: 6000
eval_episodes: 20
eval_seed: 0
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
