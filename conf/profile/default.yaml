# @package _global_
# What `dvc repro` runs, cut towards a 20-minute budget on 2 cores that it does not meet (32 min from a fresh
# clone: README, "Results of the default run"): nine simulated missions of 320 s (the real logs' are 400 s:
# profile=full), the configured model over 3 seeds (5 epochs), the paper setup (3), a short study.
profile_name: default
simulate:
  duration_s: 320.0
