# Issue 17: driver_chosen (recipes/driver.yaml + data.store_executed: false) with the route mask
# (data.env_kwargs.route_mask: true): within route_horizon (200 m) of where a CAV must be in its goal lane, a lane
# change that adds a lane to cross to it is masked, as SUMO's strategic lane changing makes none. Aimed at the
# failures of docs/results.md §7.4: merge, main-road CAVs caught at the end of the acceleration lane; off-ramp,
# exit-1 CAVs that reach lane 0 after their diverge. Training seeds 0 and 1, seed for seed with
# driver_chosen_merge; 100 VALIDATION episodes (seeds 5000-5099); held-out curves on seeds 5000-5019.
#   gitsr experiment --config experiments/driver_chosen_routemask_merge.yaml
name: driver_chosen_routemask_merge
recipes: [driver]
seeds: [0, 1]
overrides: {data.store_executed: false, data.env_id: gitsr/HighwayMerge-v0, data.env_kwargs.route_mask: true}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
