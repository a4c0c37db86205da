# Issue 18: the paper's three main representations under the strong learner of issue 17 (recipes/driver.yaml v3),
# on the offramp task: every trial is driver.yaml with only its recipe's branches (model.q_network.init_args.branches;
# the dueling head, the learner, the shield, the route mask and the rewards stay the driver's), 5 training seeds of
# the recipe's full 1000 episodes, evaluated (last.ckpt) on the 100 TEST episodes (seeds 7000-7099) under the task's
# own reward: nothing is selected in issue 18, so its evaluation is the test range's. The four ablations, and the
# ablation pairs, are experiments/strong_third_offramp.yaml (a third of the budget, every recipe there).
#   gitsr experiment --config experiments/strong_offramp.yaml && gitsr report runs/experiments/strong_offramp
# Ran so far (docs/results.md §8.4-8.5, copies of this file with recipes and seeds cut): madqn seeds 0-4 (again as experiments/driver4_offramp.yaml, the same configuration: the same test results), madqn_transformer seeds 0-4 (seed 0 again, its first run's folders lost); gitsr not yet (v3's trials of §7.8 are its configuration). Then (§8.5, 7 seeds a side) seeds 5-6 of all three and madqn_transformer seeds 0-4 again (their evaluation files lost); every evaluation file is in docs/results/strong_offramp/test7000/. Then seeds 7-24 of all three, two at a time (§8.5: claims at 9-25 seeds a side). The 25 seeds of each are all run.
name: strong_offramp
base: driver_v4
take: [model.q_network.init_args.branches]
recipes: [gitsr, madqn_transformer, madqn]
seeds: [0, 1, 2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 7000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
