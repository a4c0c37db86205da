# Issue 17: v10 = v9 (recipes/driver.yaml, docs/results.md §7.14) retrained unchanged, with the checkpoint of every
# held-out validation kept (validation save_each: episode-<e>.ckpt every 100 training episodes), so that where each
# seed stops can be chosen afterwards on the validation range (scripts/select_checkpoints.py, the rule of §7.15).
# Why: v9's held-out curves (docs/results/driver9_*/validation5000/*-curve.jsonl) show the merge task's speed
# falling as its success rises, from 18.81 m/s at episode 1400 to 18.09 at 2000, while on the off-ramp task the
# speed at episodes 1200-1900 (17.7-17.95) is above that at 2000 (17.63): the last checkpoint is not the fastest
# one that succeeds. Training is v9's: the checkpoint of episode 2000 is v9's last.ckpt, trained again.
# Ran once (docs/results.md §7.15): every episode-2000 checkpoint reproduced v9's exactly; v10 was not chosen
# (off-ramp speed on validation 17.607 m/s, under SUMO's driver's 17.617), so v9 stays recipes/driver.yaml.
#   gitsr experiment --config experiments/driver10_merge.yaml
name: driver10_merge
base: driver
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest_lanes]
seeds: [0, 1, 2, 3, 4]
overrides: {data.env_id: gitsr/HighwayMerge-v0}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, route_commit: 80.0}
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_each: true}
