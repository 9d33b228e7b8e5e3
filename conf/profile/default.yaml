# @package _global_
# What `dvc repro` runs, cut to the 20-minute budget on 2 cores (README, "Results of the default run"): nine
# simulated missions of 320 s (the real logs' are 400 s: profile=full), every one a test fold in turn (each fold
# trains on seven of the others and validates on the eighth), the configured model over 3 seeds and the paper
# setup with the same budget (5 epochs), side by side in one process per fold (train.jobs), a study of 3 trials.
profile_name: default
simulate:
  duration_s: 320.0
tune:
  n_trials: 3
