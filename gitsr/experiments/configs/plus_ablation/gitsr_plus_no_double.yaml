# gitsr_plus with the plain DQN target (double_dqn false) instead of double DQN; everything else as in
# recipes/gitsr_plus.yaml (tests/test_recipes.py checks that this is the only difference).
trainer:
  max_epochs: 500
  logger:
    init_args: {name: gitsr_plus_no_double}
model:
  gamma: 0.98
  double_dqn: false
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
data:
  env_kwargs: {action_mask: true, w_success: 100.0}
  per_cav_reward: true
  n_step: 3
  prioritized: true
  beta_steps: 30000
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 6000
