# driver: one learner recipe for both tasks (issue 17), identical but for data.env_id.
# gitsr_plus (docs/results.md §4: the GITSR encoders, a dueling double DQN with 3-step returns, prioritized
# replay, action masking and per-CAV rewards) plus:
#   - the joint-action shield (cav_safety: shield, gitsr/envs/shield.py): the CAVs' joint action is made safe
#     before it runs; its rule 2c counts only the HDVs ahead (shield_hdv_cut_in: ahead: SUMO makes an edge's
#     lane changes front to back, so an HDV behind sees the CAV's change first);
#   - the route mask (route_mask: true): near where a CAV must be in its goal lane, no lane change away from it;
#   - the replay stores the actions the policy chose (data.store_executed: false): the shield is part of the
#     env, and a refused change is learned as what it does there (docs/results.md §7.3-7.4);
#   - potential-based route shaping, w_route 10 with route_gamma = the learner's gamma 0.98 (the optimal
#     policy is unchanged; docs/results.md §7);
#   - w_success 100: every task's success term (off-ramp: took its own ramp; merge: reached the road's end);
#   - 1000 training episodes (a third of the paper's 3000).
# Until docs/results.md §7.7 it stored the executed actions and had neither the route mask nor rule 2c for HDVs
# ahead only (§7.2-7.6 ran that recipe, with overrides where named).
#   gitsr fit --config driver                                        # the off-ramp task
#   gitsr fit --config driver --data.env_id gitsr/HighwayMerge-v0    # the merge task
# Score it under a task's own reward, with and without the shield:
#   gitsr evaluate --checkpoint ... --env-kwargs '{"w_success": 0, "w_route": 0}'
#   gitsr evaluate --checkpoint ... --env-kwargs '{"w_success": 0, "w_route": 0, "cav_safety": "off"}'
trainer:
  max_epochs: 1000
  logger:
    init_args: {name: driver}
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
  env_kwargs: {action_mask: true, route_mask: true, cav_safety: shield, shield_hdv_cut_in: ahead, w_success: 100.0,
               w_route: 10.0, route_gamma: 0.98}
  store_executed: false
  per_cav_reward: true
  n_step: 3
  prioritized: true
  beta_steps: 30000
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 6000
