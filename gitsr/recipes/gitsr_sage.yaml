# GITSR with GraphSAGE (DenseSAGEConv) in place of the GCN.
# Paper scale (Table II): 3000 episodes.
#   gitsr fit --config gitsr_sage
# The input widths come from the env (lazy first layers): no in_dim here, so the recipe runs
# unchanged with other env arguments and on other tasks. Swap an encoder by its class_path
# (with its full init_args).
trainer:
  logger:
    init_args: {name: gitsr_sage}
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
                conv: torch_geometric.nn.DenseSAGEConv
