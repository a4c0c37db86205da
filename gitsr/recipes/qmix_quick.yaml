# QMIX, quick: a few minutes on a 2-core CPU; the network of recipes/qmix.yaml, less experience.
#   gitsr fit --config qmix_quick
trainer:
  max_epochs: 300
  logger:
    init_args: {name: qmix_quick}
model:
  class_path: gitsr.rl.QMIX
  prior_init_args: keep  # MADQN's shared settings of defaults.yaml (gamma, Adam 1e-4, ...) stay
  init_args:
    q_network:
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
    mixer:
      class_path: gitsr.models.QMixer
      init_args: {embed_dim: 32, hidden_dim: 64}
data:
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 6000
