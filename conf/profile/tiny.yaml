# @package _global_
# The whole pipeline in under two minutes on 2 cores: tests and checks use it.
profile_name: tiny
simulate:
  n_missions: 3
  duration_s: 80.0
split:                    # two folds: the third mission only trains and validates
  test_missions: [Trajectory1, Trajectory2]
  n_val: 1                # three missions leave one to validate
model:
  D: 16
  h: 2
  ffe: 32
  b: 1
  k: 1
train:
  seeds: [42, 43]
  batch_size: 32
  max_epochs: 2
  patience: 1
paper_setup:
  model: {D: 16, h: 2, ffe: 32, b: 1, k: 1}
  train: {batch_size: 32, max_epochs: 2, patience: 1}
horizon:                  # one outage of each 80 s mission
  max_s: 30
navigate:
  outage_s: [10, 30]
evaluate:
  noise_draws: 2
  bootstrap: 200
tune:                     # a study of seconds
  n_trials: 3
  max_epochs: 1
  space:
    alpha: [1, 2]
    beta: [1, 1]
    D: [8, 16]
    h: [1, 2]
    ffe: [16, 32]
    b: [1, 1]
    k: [1, 2]
    lr: [0.001, 0.003]
