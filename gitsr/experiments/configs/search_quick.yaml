# A hyperparameter search of the quick recipe on Ray Tune: 8 samples of the space, each validated every 25
# episodes on validation seeds 5000-5009; ASHA stops the samples that trail from episode 75 on.
#   gitsr tune --config search_quick      (runs/searches/search_quick/best.yaml is the best sample as a recipe)
name: search_quick
recipe: quick
space:
  model.optimizer.init_args.lr: {loguniform: [3.0e-5, 1.0e-3]}
  model.target_sync_every: {choice: [250, 500, 1000]}
  data.train_every: {choice: [1, 2]}
num_samples: 8
metric: success_rate
mode: max
validation: {every_n_episodes: 25, episodes: 10}
grace_period: 75
reduction_factor: 3
overrides:
  trainer.max_epochs: 300
seed: 0
cpus_per_trial: 1
