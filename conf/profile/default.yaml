# @package _global_
# What `dvc repro` runs, cut to the 20-minute budget on 2 cores (README, "Results of the default run"): nine
# simulated missions of 320 s (the real logs' are 400 s: profile=full), the first four of them test folds in turn
# (each fold still trains on seven of the others and validates on the eighth; from a fresh clone a fold's four
# entries cost 3.0 min, the environment, the stages around them and the study 4.7 min), the configured model over
# 3 seeds (5 epochs), the paper setup (3), a study of 3 trials.
profile_name: default
simulate:
  duration_s: 320.0
split:
  test_missions: [Trajectory1, Trajectory2, Trajectory3, Trajectory4]
tune:
  n_trials: 3
