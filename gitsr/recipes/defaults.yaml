# Shared by every recipe: `gitsr fit` reads this file first, then the recipe (`--config`), then the
# command line; each later one overrides what it sets. A recipe file says only what differs.
# These are the paper's settings (Table II, "Implementation details") and the choices it leaves
# open (see the README's Training section).
seed_everything: 0
trainer:
  max_epochs: 3000  # one epoch = one training episode
  logger:
    class_path: lightning.pytorch.loggers.WandbLogger
    init_args: {project: gitsr, save_dir: runs, offline: true, name: gitsr}
model:
  class_path: gitsr.rl.MADQN  # the learner; a recipe names another by its class_path
  init_args:
    gamma: 0.9
    double_dqn: false
    target_sync_every: 500
    huber_delta: 1.0
    optimizer:
      class_path: torch.optim.Adam
      init_args: {lr: 1.0e-4, fused: true}  # fused Adam: 4x faster steps on CPU than the default
data:
  class_path: gitsr.rl.ReplayDataModule  # the learner's experience; on-policy learners: gitsr.rl.RolloutDataModule
  init_args:
    env_id: gitsr/HighwayOffRamp-v0
    env_kwargs: {}
    batch_size: 32
    buffer_size: 1000000
    warmup_steps: 20000
    epsilon_start: 0.99
    epsilon_end: 0.001
    epsilon_decay_steps: 40000
    train_every: 2  # one update every 2 env steps (the paper leaves it open; see README)
    seed: 0
