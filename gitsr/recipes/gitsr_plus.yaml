# GITSR+: the GITSR encoders (as in gitsr.yaml) with the DQN components and settings that did best in the
# sweeps of docs/results.md §4, on the off-ramp task with cav_safety "off":
#   - action masking (the env's safe-gap rule, gitsr/envs/masking.py): act and bootstrap over allowed actions
#   - per-CAV rewards: each CAV's TD target uses its own reward (info["cav_reward"]), not the team's
#   - a success term in the reward: w_success 100 per CAV that takes its own ramp (the paper's three terms
#     stay, with their weights; the paper's reward alone pays for crawling before the exit, not for leaving)
#   - gamma 0.98, 3-step returns, proportional prioritized replay, a dueling head, double DQN
#   - the quick schedule: 2000 warm-up steps, epsilon over 6000 steps, 500 episodes
#   gitsr fit --config gitsr_plus
# Its held-out figures, against the target of issue 7, are in docs/results.md §4. Score it under the
# paper's reward with: gitsr evaluate --checkpoint ... --env-kwargs '{"w_success": 0.0}'
trainer:
  max_epochs: 500
  logger:
    init_args: {name: gitsr_plus}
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
data:
  env_kwargs: {action_mask: true, w_success: 100.0}
  per_cav_reward: true
  n_step: 3
  prioritized: true
  beta_steps: 30000
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 6000
