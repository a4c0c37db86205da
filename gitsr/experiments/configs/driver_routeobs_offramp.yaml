# Issue 17: does the route in the observation (experiments/sweep/driver_routeobs.yaml: recipes/driver.yaml plus
# route_observation and a VectorBranch) beat recipes/driver.yaml on the off-ramp task? Training seeds 0 and 1,
# 1000 episodes, evaluated like experiments/driver_offramp.yaml on 100 VALIDATION episodes (seeds 5000-5099), so
# the two compare seed for seed.
#   gitsr experiment --config experiments/driver_routeobs_offramp.yaml
name: driver_routeobs_offramp
recipes: [experiments/sweep/driver_routeobs.yaml]
seeds: [0, 1]
overrides: {}
eval_episodes: 100
eval_seed: 5000
references: []
cpus_per_trial: 1
max_retries: 1
eval_env_kwargs: {w_success: 0.0, w_route: 0.0}
