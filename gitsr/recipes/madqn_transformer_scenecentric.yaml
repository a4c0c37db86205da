# MADQN_Transformer with the scene-centric grid (ablation, Fig. 8).
# Paper scale (Table II): 3000 episodes.
#   gitsr fit --config madqn_transformer_scenecentric
# The input widths come from the env (lazy first layers): no in_dim here, so the recipe runs
# unchanged with other env arguments and on other tasks. Swap an encoder by its class_path
# (with its full init_args).
trainer:
  logger:
    init_args: {name: madqn_transformer_scenecentric}
model:
  q_network:
    class_path: gitsr.models.QNetwork
    init_args:
      head_hidden: [256]
      n_actions: 9
      branches:
        - class_path: gitsr.models.GridBranch
          init_args:
            frame: scene
            encoder:
              class_path: gitsr.encoders.SceneTransformer
              init_args: {embed_dim: 128, depth: 2, heads: 4, head_dim: 32, mlp_ratio: 2.0, dropout: 0.0}
