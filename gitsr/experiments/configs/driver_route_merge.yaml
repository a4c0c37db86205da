# Issue 17, a first piece: the same two recipes as driver_route_offramp.yaml, unchanged, on the merge task
# (only data.env_id differs). Two training seeds each, 500 episodes, evaluated on 50 VALIDATION episodes
# (seeds 5000-5049), under the task's own reward.
#   gitsr experiment --config experiments/driver_route_merge.yaml
name: driver_route_merge
recipes: [gitsr_plus, experiments/sweep/driver_route.yaml]
seeds: [0, 1]
overrides: {data.env_id: gitsr/HighwayMerge-v0}
eval_episodes: 50
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
