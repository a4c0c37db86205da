# Issue 17, a probe (1 seed): v9 (recipes/driver.yaml) with the potential-based progress shaping (w_progress 20:
# Phi = -(metres left to the CAV's diverge) / 100, discounted by route_gamma = gamma, so the optimal policy is
# unchanged). Why: v9's CAVs brake to 4.7-8.6 m/s in rows 1-2 before changing toward the exit lane, where SUMO's
# driver keeps 10.5-14.5 (docs/results.md §7.11, §7.14); under the task's reward plus the success term speed pays
# only through the discounted success, many steps later, and the route shaping's pressure charges each metre
# driven short of the goal lane. A term that pays each metre in the step it is driven may let the learner find
# the policy that keeps its speed. Off-ramp, seed 0, against v10's seed 0 (the same training but this term).
#   gitsr experiment --config experiments/driver11_progress20_offramp.yaml
name: driver11_progress20_offramp
base: driver
take: [model.q_network.init_args.branches]
recipes: [madqn_nearest_lanes]
seeds: [0]
overrides: {data.env_kwargs.w_progress: 20.0}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, w_progress: 0.0, route_commit: 80.0}
references: []
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000, save_each: true}
