# The paper's 7 methods x 5 seeds, each evaluated greedily on 100 held-out episodes (seeds 7000-7099),
# at the reduced grid's scale (300 episodes, 2000 warm-up steps, epsilon over 6000 steps) instead of
# Table II's 3000 episodes: 35 paper-scale trials (about 25 min each) do not fit this 2-core machine.
#   gitsr experiment --config experiments/grid5.yaml && gitsr report runs/experiments/grid5 --output docs/results/grid5
name: grid5
recipes: [gitsr, madqn_transformer, madqn, madqn_scene,
          gitsr_scenecentric, madqn_transformer_scenecentric, madqn_scene_scenecentric]
seeds: [0, 1, 2, 3, 4]
overrides:
  trainer.max_epochs: 300
  data.warmup_steps: 2000
  data.buffer_size: 100000
  data.epsilon_decay_steps: 6000
eval_episodes: 100
eval_seed: 7000
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
