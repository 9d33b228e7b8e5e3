# @package _global_
# What `dvc repro` runs, cut toward a 20-minute budget on 2 cores: nine simulated missions of 320 s (the real
# logs' are 400 s: profile=full), the configured model over 3 seeds, the paper setup, a short study.
profile_name: default
simulate:
  duration_s: 320.0
