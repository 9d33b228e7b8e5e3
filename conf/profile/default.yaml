# @package _global_
# What `dvc repro` runs: nine simulated 400 s missions, the Table 1 model, a short study.
profile_name: default
