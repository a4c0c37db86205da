# Issue 17: candidate v6 = v5 (experiments/driver5_*.yaml: recipes/driver.yaml with the nearest-vehicle feature list
# of recipes/madqn_nearest.yaml) with the action mask's follower rule "idm" (env argument follower_gap: the gap
# behind a lane change is the followers' own IDM secure gap, which SUMO's lane changer asks for its own drivers, in
# place of the braking rule). Why: SUMO's driver makes 207 of its 400 off-ramp lane changes (37 of 124 merge) into
# gaps the braking rule's mask refuses, 166 (24) of them for the follower (scripts/gap_acceptance.py, validation
# 5000-5099), and v4's and v5's CAVs wait at about 3 m/s for larger gaps (docs/results.md §7.9). The mask is the
# shield's rule 2a too, so both use it. On the off-ramp task, 5 training seeds of 1000 episodes, evaluated (last.ckpt)
# on 100 VALIDATION episodes (seeds 5000-5099) under the task's own reward with route_commit 80 m (v4's chosen way to
# run it, §7.9); held-out curves: 20 validation episodes (seeds 5000-5019) every 100 training episodes. It is
# selected (or not) on this range by the rule of docs/results.md §7.11, and the choice is reported once on a test
# range no run has looked at (10000-10099).
#   gitsr experiment --config experiments/driver6_offramp.yaml
name: driver6_offramp
base: driver_v4
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest]
seeds: [0, 1, 2, 3, 4]
overrides: {data.env_kwargs.follower_gap: idm}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, route_commit: 80.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
