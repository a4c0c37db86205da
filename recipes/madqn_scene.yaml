# MADQN with scene representation (ablation): feature list -> MLP, agent-centric grid -> MLP.
# Paper scale (Table II): 3000 episodes.
#   gitsr fit --config recipes/madqn_scene.yaml
# Swap an encoder by changing its class_path (and giving its full init_args).
seed_everything: 0
trainer:
  max_epochs: 3000  # one epoch = one training episode
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args: {project: gitsr, save_dir: runs, offline: true, name: madqn_scene}
model:
  gamma: 0.9
  double_dqn: false
  target_sync_every: 500
  huber_delta: 1.0
  optimizer:
    class_path: torch.optim.Adam
    init_args: {lr: 1.0e-4, fused: true}  # fused Adam: 4x faster steps on CPU than the default
  q_network:
    class_path: gitsr.models.QNetwork
    init_args:
      head_hidden: [256]
      n_actions: 9
      branches:
        - class_path: gitsr.models.FeatureListBranch
          init_args:
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {in_dim: 150, hidden_dims: [256], out_dim: 128}
        - class_path: gitsr.models.GridBranch
          init_args:
            frame: agent
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {in_dim: 153, hidden_dims: [256], out_dim: 128}
data:
  env_id: gitsr/HighwayOffRamp-v0
  env_kwargs: {}
  batch_size: 32
  buffer_size: 1000000
  warmup_steps: 20000
  epsilon_start: 0.99
  epsilon_end: 0.001
  epsilon_decay_steps: 40000
  train_every: 2  # one update every 2 env steps (the paper leaves it open; see README)
  seed: 0
