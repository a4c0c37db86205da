# The learners side by side on the merge task (issue 16): MADQN (recipes/quick.yaml), QMIX (qmix_quick), VDN (vdn_quick),
# MAPPO (mappo_quick) and IPPO (ippo_quick), all with the GITSR encoders and the task's own reward, the same
# budget of 200 training episodes, 3 training seeds each, every policy evaluated greedily on 50 held-out test
# episodes (seeds 7000-7049) beside the reference policies on the same episodes.
#   gitsr experiment --config experiments/learners_merge.yaml && gitsr report runs/experiments/learners_merge
name: learners_merge
recipes: [quick, qmix_quick, vdn_quick, mappo_quick, ippo_quick]
seeds: [0, 1, 2]
overrides:
  trainer.max_epochs: 200
  data.env_id: gitsr/HighwayMerge-v0
eval_episodes: 50
eval_seed: 7000
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
