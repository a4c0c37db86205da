# Issue 17, a probe (2 seeds): recipes/driver.yaml (v6) with the potential-based route shaping three times as strong
# (w_route 30 instead of 10; still route_gamma = gamma, so the optimal policy is unchanged). Why: v6's CAVs brake
# in their lane at speed by choice (550 of 798 steps short of the goal lane, 3 forced by the mask; docs/results.md
# §7.11) and then wait for a gap; a stronger pull toward the goal lane early may make the learner take a gap before
# it slows. Off-ramp, 1000 episodes, validation 5000-5099 with route_commit 80 m, as v6's selection ran.
#   gitsr experiment --config experiments/driver6_route30_offramp.yaml
name: driver6_route30_offramp
recipes: [driver]
seeds: [0, 1]
overrides: {data.env_kwargs.w_route: 30.0}
eval_episodes: 100
eval_seed: 5000
eval_env_kwargs: {w_success: 0.0, w_route: 0.0, route_commit: 80.0}
references: []
cpus_per_trial: 1
max_retries: 1
validation: {every_n_episodes: 100, episodes: 20, seed: 5000}
