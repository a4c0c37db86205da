# Transfer, step 1: GITSR (the quick recipe) on the off-ramp task with 4 lanes, whose grid rows (4) and
# features (12) have the widths of the merge task's 3 lanes + ramp row, so its encoders fit there.
#   gitsr experiment --config experiments/transfer_source.yaml   (then experiments/transfer.yaml)
name: transfer-source
recipes: [quick]
seeds: [0]
overrides:
  data.env_kwargs: {n_lanes: 4}
eval_episodes: 50
eval_seed: 0
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
