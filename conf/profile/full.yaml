# @package _global_
# The default run without its cuts to the 20-minute budget: nine simulated missions of 400 s, the
# real logs' length, each a test fold in turn, trained 16 epochs (the paper setup the same), a study of 6 trials. It
# took 56 min on 2 cores that a test run shared; profile=paper goes further.
profile_name: full
train:
  max_epochs: 16
  patience: 16
paper_setup:
  train: {max_epochs: 16, patience: 16}
tune:
  max_epochs: 8
