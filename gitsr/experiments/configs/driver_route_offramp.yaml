# Issue 17, a first piece: does potential-based route shaping help gitsr_plus on the off-ramp task?
# Two training seeds each, 500 episodes, evaluated on 50 VALIDATION episodes (seeds 5000-5049: selection
# happens here; the test range 7000-7099 is for the final recipe only), under the paper's reward.
#   gitsr experiment --config experiments/driver_route_offramp.yaml
name: driver_route_offramp
recipes: [gitsr_plus, experiments/sweep/driver_route.yaml]
seeds: [0, 1]
overrides: {}
eval_episodes: 50
eval_seed: 5000
references: [sumo, keep]
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
