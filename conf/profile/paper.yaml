# @package _global_
# The paper's scale: nine missions of ~25 min (13,886 DVL epochs in all), Table 1, full training.
profile_name: paper
simulate:
  n_missions: 9
  duration_s: 1543.0
train:
  seeds: [42, 43, 44, 45, 46]
  max_epochs: 100
  patience: 10
paper_setup:
  seeds: [42, 43, 44]
  train: {max_epochs: 100, patience: 10}
tune:                     # a real study around Table 1
  n_trials: 100
  max_epochs: 30
  prune_startup_trials: 5
  prune_warmup_epochs: 5
  space:
    D: [32, 64, 128, 256]
    ffe: [64, 128, 256, 512]
    b: [1, 4]
