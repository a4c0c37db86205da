# MADQN with a feature list that keeps its width under any vehicle count (beyond the paper): each CAV's own row of N
# next to the rows of its 13 nearest other vehicles, nearest first, their X relative to the CAV, each with a presence
# flag (gitsr.models.NearestFeatureBranch) -> MLP. The paper's MADQN (madqn.yaml) flattens the whole N, so a trained
# network runs only with the vehicle count it was trained with (docs/results.md §7.9); this one runs with more or
# fewer vehicles (the 13 nearest, or empty slots).
#   gitsr fit --config madqn_nearest
trainer:
  logger:
    init_args: {name: madqn_nearest}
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
            encoder:
              class_path: gitsr.encoders.TokenMLP
              init_args: {hidden_dims: [256], out_dim: 128}
