# Transfer, step 2: GITSR (quick recipe, 200 episodes) on the merge task from scratch, and with the encoders
# trained on the off-ramp task (experiments/transfer_source.yaml, run first) frozen or fine-tuned.
#   gitsr experiment --config experiments/transfer.yaml && gitsr report runs/experiments/transfer
name: transfer
recipes: [quick, experiments/transfer/frozen.yaml, experiments/transfer/finetuned.yaml]
seeds: [0, 1, 2]
overrides:
  trainer.max_epochs: 200
  data.env_id: gitsr/HighwayMerge-v0
eval_episodes: 50
eval_seed: 0
references: [random, sumo, keep]
cpus_per_trial: 1
max_retries: 1
