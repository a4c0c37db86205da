# Issue 17: candidate v7 = v6 (recipes/driver.yaml before §7.12) with the nearest-vehicle feature list's lanes taken relative to
# each vehicle (recipes/madqn_nearest_lanes.yaml: gitsr.models.NearestFeatureBranch, lanes: relative): every row of
# N keeps the headways of its own lane and the lanes beside it instead of one headway pair per lane of the road.
# Why: v6's input width follows the lane count, so it cannot run on a road with another lane count, one of the
# traffic settings issue 17's bar names (docs/results.md §7.11). On the off-ramp task, 5 training seeds of 1000
# episodes, evaluated (last.ckpt) on 100 VALIDATION episodes (seeds 5000-5099) under the task's own reward with
# route_commit 80 m; held-out curves: 20 validation episodes (seeds 5000-5019) every 100 training episodes. It is
# selected (or not) on this range by the rule of docs/results.md §7.12, and the choice is reported once on a test
# range no run has looked at (11000-11099).
#   gitsr experiment --config experiments/driver7_offramp.yaml
name: driver7_offramp
base: driver_v7
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest_lanes]
seeds: [0, 1, 2, 3, 4]
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, route_commit: 80.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
