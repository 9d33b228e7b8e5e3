# @package _global_
# What `dvc repro` runs, cut to a 20-minute budget on 2 cores (15 to 25 min from a fresh clone, with the
# machine's speed): nine simulated missions of 320 s (the real logs' are 400 s: profile=full), the configured
# model over 3 seeds (5 epochs), the paper setup (3), a short study.
profile_name: default
simulate:
  duration_s: 320.0
