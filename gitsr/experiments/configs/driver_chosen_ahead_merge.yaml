# Issue 17: driver_chosen (recipes/driver.yaml + data.store_executed: false) trained with the shield's rule 2c
# for HDVs ahead only (shield_hdv_cut_in: ahead), on the merge task. Evaluated with it, the driver_chosen
# policies trained with "all" gained 0.014 success here with no collision (docs/results.md §7.4): does training
# with it gain more? Training seeds 0 and 1, seed for seed with driver_chosen_merge; 100 VALIDATION episodes.
#   gitsr experiment --config experiments/driver_chosen_ahead_merge.yaml
name: driver_chosen_ahead_merge
recipes: [driver]
seeds: [0, 1]
overrides: {data.store_executed: false, data.env_id: gitsr/HighwayMerge-v0, data.env_kwargs.shield_hdv_cut_in: ahead}
eval_episodes: 100
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_best: false}
