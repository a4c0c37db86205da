# Issue 18, item 3: GITSR+ minus each component that experiments/plus_ablation.yaml left in place (3-step returns,
# prioritized replay, the dueling head, double DQN), 3 seeds each, with the full recipe's seeds 0-2 trained again in
# the same grid (its trial folders of experiments/plus.yaml are not kept), evaluated on the same 100 held-out
# episodes (seeds 7000-7099) under the paper's reward, as plus_ablation.yaml.
#   gitsr experiment --config experiments/plus_components.yaml
#   gitsr report runs/experiments/plus_components --output docs/results/plus_components \
#       --compare gitsr_plus:gitsr_plus_no_nstep --compare gitsr_plus:gitsr_plus_no_per \
#       --compare gitsr_plus:gitsr_plus_no_dueling --compare gitsr_plus:gitsr_plus_no_double
name: plus_components
recipes: [gitsr_plus, experiments/plus_ablation/gitsr_plus_no_nstep.yaml, experiments/plus_ablation/gitsr_plus_no_per.yaml,
          experiments/plus_ablation/gitsr_plus_no_dueling.yaml, experiments/plus_ablation/gitsr_plus_no_double.yaml]
seeds: [0, 1, 2]
overrides: {}
eval_episodes: 100
eval_seed: 7000
eval_env_kwargs: {w_success: 0.0}
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
