# Composed from conf/ by `python -m stbeamsnet.config`; edit conf/, not this file.
seed: 42
profile_name: default
data:
  raw_dir: data/raw
paths:
  simulated: data/raw
  ingested: data/ingested
  dataset: data/dataset
  split: data/split
  models: models
  predictions: reports/predictions
  metrics: reports/metrics.json
  fold_metrics: reports/fold_metrics
  horizon: reports/horizon
  horizon_metrics: reports/horizon.json
  tuning: reports/tuning
  figures: reports/figures
simulate:
  n_missions: 9
  duration_s: 400.0
calibrate:
  real_dir: ../shared/data/snapir-akit
  sim_dir: null
  out_json: reports/calibration.json
  out_md: reports/calibration.md
ingest:
  window: 100
  max_imu_gap_s: 0.05
  min_epochs: 10
dataset:
  n_past: 3
  train_on: all
  noise:
    theta_deg: 20.0
    scale_factor: 0.007
    bias_mps: 0.0001
    std_mps: 0.042
outage:
  period_s: 4
  length_s: 1
horizon:
  max_s: 30
split:
  test_missions:
  - Trajectory1
  - Trajectory2
  - Trajectory3
  - Trajectory4
  - Trajectory5
  - Trajectory6
  - Trajectory7
  - Trajectory8
  - Trajectory9
  n_val: 1
model:
  alpha: 2
  beta: 1
  gamma: 1
  D: 128
  h: 8
  ffe: 256
  b: 2
  k: 3
train:
  fold: all
  lr: 0.001
  batch_size: 64
  max_epochs: 12
  patience: 4
  threads: 2
  resume: true
  target: residual
mlflow:
  tracking_uri: null
  experiment: st-beamsnet
tune:
  fold: Trajectory1
  n_trials: 6
  max_epochs: 8
  storage: null
  study_name: st-beamsnet
  tpe_startup_trials: 10
  prune_startup_trials: 2
  prune_warmup_epochs: 2
  heartbeat_s: 10
  worker: false
  space:
    alpha:
    - 1
    - 3
    beta:
    - 1
    - 2
    D:
    - 32
    - 64
    - 128
    h:
    - 2
    - 4
    - 8
    ffe:
    - 64
    - 128
    - 256
    b:
    - 1
    - 3
    k:
    - 1
    - 4
    lr:
    - 0.0003
    - 0.003
