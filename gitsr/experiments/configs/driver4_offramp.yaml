# Issue 17: candidate v4 = recipes/driver.yaml v3 with the paper's MADQN feature-list branch in place of GITSR's
# encoders (base: driver, take: the branches of recipes/madqn.yaml; the dueling head, the learner, the shield, the
# route mask and the rewards stay the driver's), on the offramp task, 5 training seeds of 1000 episodes, evaluated
# (last.ckpt) on 100 VALIDATION episodes (seeds 5000-5099) under the task's own reward; held-out curves: 20
# validation episodes (seeds 5000-5019) every 100 training episodes, best.ckpt kept by their success. The same
# configuration ran on the old test range (7000-7099) in issue 18 (docs/results.md §8.4), so issue 17 selects it
# on this validation range and reports it once on a fresh test range (8000-8099), afterwards, from the checkpoints.
#   gitsr experiment --config experiments/driver4_offramp.yaml
name: driver4_offramp
base: driver_v4
take: [model.q_network.init_args.branches]
recipes: [madqn]
seeds: [0, 1, 2, 3, 4]
overrides: {}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
