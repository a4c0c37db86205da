# IPPO over the GITSR encoders: MAPPO (recipes/mappo.yaml) with a decentralised critic, each CAV's value from
# its own inputs only (a QNetwork with one output over the same kind of branches, its own weights).
#   gitsr fit --config ippo
# Experience is on-policy rollouts (gitsr.rl.RolloutDataModule) in place of the replay of defaults.yaml.
trainer:
  logger:
    init_args: {name: ippo}
model:
  class_path: gitsr.rl.MAPPO
  init_args:
    gamma: 0.99
    gae_lambda: 0.95
    clip: 0.2
    value_clip: 0.2
    value_coef: 0.5
    entropy_coef: 0.01
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 3.0e-4, fused: true}
    actor:
      class_path: gitsr.models.QNetwork
      init_args:
        head_hidden: [256]
        n_actions: 9
        branches:
          - class_path: gitsr.models.GridBranch
            init_args:
              frame: agent
              encoder:
                class_path: gitsr.encoders.SceneTransformer
                init_args: {embed_dim: 128, depth: 2, heads: 4, head_dim: 32, mlp_ratio: 2.0, dropout: 0.0}
          - class_path: gitsr.models.GraphBranch
            init_args:
              encoder:
                class_path: gitsr.encoders.GraphEncoder
                init_args:
                  hidden_dim: 128
                  num_layers: 2
                  conv: torch_geometric.nn.DenseGCNConv
    critic:
      class_path: gitsr.models.QNetwork
      init_args:
        head_hidden: [256]
        n_actions: 1
        branches:
          - class_path: gitsr.models.GridBranch
            init_args:
              frame: agent
              encoder:
                class_path: gitsr.encoders.SceneTransformer
                init_args: {embed_dim: 128, depth: 2, heads: 4, head_dim: 32, mlp_ratio: 2.0, dropout: 0.0}
          - class_path: gitsr.models.GraphBranch
            init_args:
              encoder:
                class_path: gitsr.encoders.GraphEncoder
                init_args:
                  hidden_dim: 128
                  num_layers: 2
                  conv: torch_geometric.nn.DenseGCNConv
data:
  class_path: gitsr.rl.RolloutDataModule
  init_args:
    env_id: gitsr/HighwayOffRamp-v0
    env_kwargs: {}
    rollout_steps: 2048
    epochs: 4
    minibatch_size: 256
    seed: 0
