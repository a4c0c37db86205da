# driver: one learner recipe for both tasks (issue 17), identical but for data.env_id.
# gitsr_plus (docs/results.md §4: a dueling double DQN with 3-step returns, prioritized replay, action masking and
# per-CAV rewards), with MADQN's representation in its fixed-width form (gitsr.models.NearestFeatureBranch: each
# CAV's row next to the rows of its 13 nearest vehicles, each row's headways taken in its own lane and the lanes
# beside it, an MLP; recipes/madqn_nearest_lanes.yaml) in place of GITSR's encoders, so that a trained policy runs
# under any vehicle count and any lane count, plus:
#   - the joint-action shield (cav_safety: shield, gitsr/envs/shield.py): the CAVs' joint action is made safe
#     before it runs; its rule 2c counts only the HDVs ahead (shield_hdv_cut_in: ahead: SUMO makes an edge's
#     lane changes front to back, so an HDV behind sees the CAV's change first);
#   - the mask's follower rule as SUMO's lane changer asks it (follower_gap: idm: the followers' IDM secure gap,
#     gitsr/envs/masking.py), for the mask and the shield;
#   - the route mask (route_mask: true): near where a CAV must be in its goal lane, no lane change away from it;
#   - the replay stores the actions the policy chose (data.store_executed: false): the shield is part of the
#     env, and a refused change is learned as what it does there (docs/results.md §7.3-7.4);
#   - potential-based route shaping, w_route 10 with route_gamma = the learner's gamma 0.98 (the optimal
#     policy is unchanged; docs/results.md §7);
#   - w_success 1000: every task's success term (off-ramp: took its own ramp; merge: reached the road's end),
#     large enough that leaving pays more than the off-ramp reward's R_intention pays for waiting before the exit
#     (up to 15 / (1 - 0.98) = 750), with the learner's reward_scale 0.1, which keeps the Q-values (and the TD
#     errors, for the Huber loss) on the scale of a success term of 100 and leaves the optimal policy as it is;
#   - 2000 training episodes (two thirds of the paper's 3000), epsilon decaying over the first 60000 training env
#     steps (about 1000 episodes) to 0.01: with the mask and the shield a random action is a safe one.
# docs/results.md §7.7-7.14: v1 (§7.2) stored the executed actions, had no route mask, all of rule 2c and w_success
# 100; v2 added the route mask, rule 2c for HDVs ahead only and the chosen actions; v3 the success term; v4 the
# MADQN feature-list branch instead of GITSR's grid Transformer and graph branches (recipes/driver_v4.yaml, the
# base of the experiments that ran it); v5 its fixed-width form; v6 v5 with follower_gap: idm (§7.11); v7
# v6 with the feature list's lanes relative to each vehicle (lanes: relative), chosen on the validation range
# (§7.12; recipes/driver_v7.yaml, the base of the experiments that ran it); v9 (this) v7 trained for 2000 episodes,
# exploring for longer (§7.14; v8, §7.13, was not chosen); v13 (§7.19) is v9 acting with the speed margin below.
#   gitsr fit --config driver                                        # the off-ramp task
#   gitsr fit --config driver --data.env_id gitsr/HighwayMerge-v0    # the merge task
# Score it under a task's own reward as the reported system acts (v13, §7.19): with route_commit 80 m (§7.9) and
# the speed margin 0.025 (§7.17-7.19: among its allowed actions within 2.5% of its best Q, the fastest), two
# policy-only layers it trains without, chosen on validation; and without the shield:
#   gitsr evaluate --checkpoint ... --speed-margin 0.025 --env-kwargs '{"w_success": 0, "w_route": 0, "route_commit": 80}'
#   gitsr evaluate --checkpoint ... --speed-margin 0.025 \
#       --env-kwargs '{"w_success": 0, "w_route": 0, "route_commit": 80, "cav_safety": "off"}'
trainer:
  max_epochs: 2000
  logger:
    init_args: {name: driver}
model:
  gamma: 0.98
  double_dqn: true
  action_masking: true
  reward_scale: 0.1
  q_network:
    class_path: gitsr.models.QNetwork
    init_args:
      n_actions: 9
      head:
        class_path: gitsr.models.DuelingHead
        init_args: {hidden: [256]}
      branches:
        - class_path: gitsr.models.NearestFeatureBranch
          init_args:
            k: 13
            lanes: relative
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {hidden_dims: [256], out_dim: 128}
data:
  env_kwargs: {action_mask: true, route_mask: true, cav_safety: shield, shield_hdv_cut_in: ahead, follower_gap: idm,
               w_success: 1000.0, w_route: 10.0, route_gamma: 0.98}
  store_executed: false
  per_cav_reward: true
  n_step: 3
  prioritized: true
  beta_steps: 30000
  buffer_size: 100000
  warmup_steps: 2000
  epsilon_decay_steps: 60000
  epsilon_end: 0.01
