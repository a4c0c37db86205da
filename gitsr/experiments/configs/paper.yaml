# The paper's comparison and ablations at full scale (Table II: 3000 episodes; 3 seeds):
#   gitsr experiment --config experiments/paper.yaml [--address <ray cluster>] && gitsr report runs/experiments/paper
name: paper
recipes: [gitsr, madqn_transformer, madqn, madqn_scene,
          gitsr_scenecentric, madqn_transformer_scenecentric, madqn_scene_scenecentric]
seeds: [0, 1, 2]
overrides: {}
eval_episodes: 50
eval_seed: 0
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 2
