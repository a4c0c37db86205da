# GITSR, quick, its encoders initialised from the off-ramp run of experiments/transfer_source.yaml (frozen).
# Same network as gitsr; shorter warm-up and exploration, fewer episodes.
# The input widths come from the env (lazy first layers): no in_dim here, so the recipe runs
# unchanged with other env arguments and on other tasks. Swap an encoder by its class_path
# (with its full init_args).
trainer:
  max_epochs: 300
  callbacks:
    - class_path: gitsr.rl.InitFromCheckpoint
      init_args:
        # relative to the folder trials run in (runs/experiments/transfer/trials/)
        checkpoint: ../../transfer-source/trials/quick-seed0/checkpoints/last.ckpt
        modules: [encoders]
        freeze: true
  logger:
    init_args: {name: quick_frozen}
model:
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
data:
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 6000
