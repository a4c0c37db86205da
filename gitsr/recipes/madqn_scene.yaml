# MADQN with scene representation (ablation): feature list -> MLP, agent-centric grid -> MLP.
# Paper scale (Table II): 3000 episodes.
#   gitsr fit --config madqn_scene
# The input widths come from the env (lazy first layers): no in_dim here, so the recipe runs
# unchanged with other env arguments and on other tasks. Swap an encoder by its class_path
# (with its full init_args).
trainer:
  logger:
    init_args: {name: madqn_scene}
model:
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
              init_args: {hidden_dims: [256], out_dim: 128}
        - class_path: gitsr.models.GridBranch
          init_args:
            frame: agent
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {hidden_dims: [256], out_dim: 128}
