# Issue 17: candidate v5 = recipes/driver.yaml (v4) with the MADQN feature list of fixed width under any vehicle count
# (recipes/madqn_nearest.yaml: each CAV's row and its 13 nearest vehicles' rows) in place of the whole list, so that
# the trained policy runs under denser and lighter traffic (v4's cannot: docs/results.md §7.9). base: driver, take:
# its branches; the dueling head, the learner, the shield, the route mask and the rewards stay the driver's. On
# the off-ramp task, 5 training seeds of 1000 episodes, evaluated (last.ckpt) on 100 VALIDATION episodes (seeds 5000-5099)
# under the task's own reward; held-out curves: 20 validation episodes (seeds 5000-5019) every 100 training
# episodes, best.ckpt kept by their success. It is selected (or not) against v4 on this validation range, and the
# choice is reported once on a test range no run has looked at (9000-9099), from the checkpoints.
#   gitsr experiment --config experiments/driver5_offramp.yaml
name: driver5_offramp
base: driver_v4
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest]
seeds: [0, 1, 2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
