# recipes/driver.yaml with the route in the observation (route_observation: true: per CAV the lanes still to
# cross to its goal lane and the distance left, what SUMO's lane-change model plans with), embedded by a third
# branch (gitsr.models.VectorBranch over obs["route"]) beside GITSR's two. A candidate for issue 17, to be
# selected on the validation range against driver.yaml.
trainer:
  max_epochs: 1000
  logger:
    init_args: {name: driver_routeobs}
model:
  gamma: 0.98
  double_dqn: true
  action_masking: true
  q_network:
    class_path: gitsr.models.QNetwork
    init_args:
      n_actions: 9
      head:
        class_path: gitsr.models.DuelingHead
        init_args: {hidden: [256]}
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
        - class_path: gitsr.models.VectorBranch
          init_args:
            key: route
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {in_dim: 2, hidden_dims: [64], out_dim: 32}
data:
  env_kwargs: {action_mask: true, cav_safety: shield, route_observation: true, w_success: 100.0, w_route: 10.0, route_gamma: 0.98}
  per_cav_reward: true
  n_step: 3
  prioritized: true
  beta_steps: 30000
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 6000
