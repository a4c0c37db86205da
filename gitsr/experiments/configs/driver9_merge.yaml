# Issue 17: candidate v9 = v7 (recipes/driver_v7.yaml, recipes/driver.yaml until §7.14) trained for 2000 episodes instead of 1000 (the bar allows 3000), exploring for longer:
# epsilon decays over 60000 training env steps to 0.01 (v7: over 6000 to 0.001, about its first 100 episodes;
# an episode is about 57 env steps under SUMO's driver), so about the first half of the 2000 episodes.
# Why: on both tasks what still misses the bar is a choice the policy makes, not what its layers allow: on the
# off-ramp task the CAVs brake to 3-5 m/s before they change toward the exit lane (docs/results.md §7.11), on the
# merge task ramp CAVs of some seeds drive beside the main-lane traffic at its speed until the acceleration lane
# ends (§7.12-7.13); v7's learner is greedy (epsilon 0.001) after its first 6000 steps, so it seldom tries what
# SUMO's driver does (keep 10-15 m/s and take a gap the mask allows), and longer training and exploration are the
# issue's levers not yet tried. With the mask and the shield a random action is a safe one, so exploring costs
# training episodes' success only. Everything else is v7's. On the merge task, 5 training seeds of 2000 episodes, evaluated (last.ckpt)
# on 100 VALIDATION episodes (seeds 5000-5099) under the task's own reward with route_commit 80 m; held-out curves:
# 20 validation episodes (seeds 5000-5019) every 100 training episodes. It is selected (or not) on this range by
# the rule of docs/results.md §7.14, and the choice is reported once on a test range no run has looked at
# (12000-12099, which v8 left unseen).
#   gitsr experiment --config experiments/driver9_merge.yaml
name: driver9_merge
base: driver_v7
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest_lanes]
seeds: [0, 1, 2, 3, 4]
overrides: {data.env_id: gitsr/HighwayMerge-v0, trainer.max_epochs: 2000,
            data.epsilon_decay_steps: 60000, data.epsilon_end: 0.01}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, route_commit: 80.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
