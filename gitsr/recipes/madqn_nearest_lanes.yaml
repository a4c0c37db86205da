# MADQN's fixed-width feature list (recipes/madqn_nearest.yaml) with its lanes taken relative to each vehicle
# (beyond the paper): every row of N, the CAV's and its 13 nearest neighbours', keeps the headways of its own lane
# and the lanes to its right and left, and whether those exist (gitsr.models.NearestFeatureBranch, lanes: relative).
# madqn_nearest's width follows the road's lane count (N has a headway pair per lane); this one's does not, so a
# network trained on one lane count runs on another, as well as under any vehicle count.
#   gitsr fit --config madqn_nearest_lanes
trainer:
  logger:
    init_args: {name: madqn_nearest_lanes}
model:
  q_network:
    class_path: gitsr.models.QNetwork
    init_args:
      head_hidden: [256]
      n_actions: 9
      branches:
        - class_path: gitsr.models.NearestFeatureBranch
          init_args:
            k: 13
            lanes: relative
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {hidden_dims: [256], out_dim: 128}
