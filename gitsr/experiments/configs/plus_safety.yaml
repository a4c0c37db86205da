# GITSR+ with SUMO's safety checks on for the CAVs (cav_safety "sumo": speed mode 31, lane-change mode 512),
# a different, collision-free task, with the reference policies under the same setting; 2 training seeds
# (the machine time there was), 100 held-out episodes (seeds 7000-7099) under the paper's reward.
#   gitsr experiment --config experiments/plus_safety.yaml && gitsr report runs/experiments/plus_safety
name: plus_safety
recipes: [gitsr_plus]
seeds: [0, 1]
overrides:
  data.env_kwargs: "{action_mask: true, w_success: 100.0, cav_safety: sumo}"
eval_episodes: 100
eval_seed: 7000
eval_env_kwargs: {w_success: 0.0}
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
