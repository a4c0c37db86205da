# Issue 18: the paper's seven representations under the strong learner of issue 17 (recipes/driver.yaml v3), on the
# merge task, at a third of the recipe's budget (334 of 1000 episodes; epsilon decays over the same 6000 steps):
# every trial is driver.yaml with only its recipe's branches (model.q_network.init_args.branches), 5 training seeds,
# evaluated (last.ckpt) on the 100 TEST episodes (seeds 7000-7099) under the task's own reward. The agent- vs
# scene-centric pairs and the scene-representation ablation are compared here, each pair at one budget; the three
# main methods at the full budget are experiments/strong_merge.yaml.
#   gitsr experiment --config experiments/strong_third_merge.yaml && gitsr report runs/experiments/strong_third_merge
name: strong_third_merge
base: driver_v4
take: [model.q_network.init_args.branches]
recipes: [gitsr, madqn_transformer, madqn, madqn_scene,
          gitsr_scenecentric, madqn_transformer_scenecentric, madqn_scene_scenecentric]
seeds: [0, 1, 2, 3, 4]
overrides: {data.env_id: gitsr/HighwayMerge-v0, trainer.max_epochs: 334}
eval_episodes: 100
eval_seed: 7000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
