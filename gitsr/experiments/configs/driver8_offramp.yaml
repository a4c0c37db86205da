# Issue 17: candidate v8 = v7 (recipes/driver_v7.yaml, recipes/driver.yaml until §7.14) with the shield's rule 2c counting only the HDVs ahead that would
# cut in by a change to the left (env argument shield_hdv_cut_in: ahead_left, for a CAV's change to the right).
# Why: v7's merge failures are ramp CAVs whose merges the shield refused, 34 of 35 such refusals kept with rule 2c
# off (an HDV two lanes to the left, ahead, predicted to change right into the target lane; scripts/failure_trace.py,
# seed 0, validation), while SUMO's HDVs made no change to the right in 100 merge episodes and 24 (against 116 to the left)
# in 100 off-ramp episodes of SUMO's driver (scripts/gap_acceptance.py --hdvs; docs/results.md §7.13). On the
# off-ramp task, 5 training seeds of 1000 episodes, evaluated (last.ckpt) on 100 VALIDATION episodes (seeds 5000-5099)
# under the task's own reward with route_commit 80 m; held-out curves: 20 validation episodes every 100 training
# episodes. It is selected (or not) on this range by the rule of docs/results.md §7.13, and the choice is reported
# once on a test range no run has looked at (12000-12099).
#   gitsr experiment --config experiments/driver8_offramp.yaml
name: driver8_offramp
base: driver_v7
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest_lanes]
seeds: [0, 1, 2, 3, 4]
overrides: {data.env_kwargs.shield_hdv_cut_in: ahead_left}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, route_commit: 80.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
