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
  forecasts: reports/forecasts
  predictions: reports/predictions
  metrics: reports/metrics.json
  fold_metrics: reports/fold_metrics
  horizon: reports/horizon
  horizon_metrics: reports/horizon.json
  navigation: reports/navigation.json
  tuning: reports/tuning
  figures: reports/figures
calibrate:
  real_dir: ../shared/data/snapir-akit
  sim_dir: null
  out_json: reports/calibration.json
  out_md: reports/calibration.md
ingest:
  window: 100
  imu_rate_hz: 100.0
  imu_rate_range_hz:
  - 40.0
  - 1000.0
  max_dvl_rate_hz: 10.0
  max_imu_gap_s: 0.05
  min_epochs: 10
  window_tolerance: 0.2
  time_tol_s: 1.0e-06
  acc_norm_range_mps2:
  - 8.8
  - 10.8
  gyro_max_radps: 5.0
  speed_max_mps: 10.0
  invalid_dvl: mask
  dvl_sentinels_mps:
  - -32.768
  - -32768.0
  dvl_sentinel_tol_mps: 0.0005
  dvl_zero_mps: 0.01
  moving_speed_mps: 0.3
  dvl_max_jump_mps: 1.5
  max_stale_s: 3.0
  bias_alpha: 1.0e-06
  bias_r_mps:
  - 0.03
  - 0.04
  - 0.03
  bias_q_mps:
  - 0.02
  - 0.03
  - 0.02
  bias_turn_mps_per_rad:
  - 0.2
  - 0.6
  - 0.6
  bias_accel_mps2: 0.02
  bias_confirm: 3
  bias_tau_s: 30.0
  bias_axes: []
  bias_lag_s: null
  max_frozen_s: 2.0
  max_saturated_s: 0.2
  acc_norm_interval_range_mps2:
  - 8.0
  - 11.6
  gyro_gt_ratio_range:
  - 0.1
  - 10.0
  gyro_gt_window_s: 60.0
  min_gt_rate_radps: 0.005
dataset:
  n_past: 3
  imu_intervals: 4
  train_on: all
  noise:
    theta_deg: 20.0
    scale_factor: 0.007
    bias_mps: 0.0001
    std_mps: 0.042
  levelling:
    tau_s: 30.0
    dvl_age_s: 60
    axes: []
outage:
  period_s: 4
  length_s: 1
horizon:
  max_s: 60
navigate:
  outage_s:
  - 10
  - 30
  - 60
  max_clock_offset_s: 3.0
  adaptive: true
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
  n_val: 2
model:
  alpha: 2
  beta: 1
  gamma: 10
  D: 64
  h: 8
  ffe: 128
  b: 2
  k: 3
  dvl_gamma: 1
  integrals: true
  rotation: true
  levelled: true
train:
  fold: all
  seeds:
  - 42
  - 43
  - 44
  seed: null
  export: first
  setup: configured
  lr: 0.001
  batch_size: 64
  max_epochs: 5
  patience: 5
  threads: 1
  jobs: 2
  resume: true
  target: blended
  fresh_noise: true
  imu_intervals: 4
  optimizer: adamw
  weight_decay: 0.01
  schedule: onecycle
  mirror: false
  val_draws: 3
  ema_decay: 0.98
  rollout: 0.1
  rollout_s: 30
  rollout_weight: 0.5
paper_setup:
  seeds:
  - 42
  model:
    alpha: 2
    beta: 1
    gamma: 1
    D: 128
    h: 8
    ffe: 256
    b: 2
    k: 3
    dvl_gamma: 1
    integrals: false
    rotation: false
    levelled: false
  train:
    lr: 0.001
    batch_size: 64
    max_epochs: 5
    patience: 5
    target: residual
    fresh_noise: false
    imu_intervals: 1
    optimizer: adam
    weight_decay: 0.0
    schedule: constant
    mirror: false
    val_draws: 1
    ema_decay: 0.0
    rollout: 0.0
    export: none
evaluate:
  noise_draws: 5
  bootstrap: 2000
  block_epochs: 10
  prior_epochs: 10
holdout:
  seed: 3047
  n_missions: 9
  dir: data/holdout
  out_md: reports/holdout.md
  out_json: reports/holdout.json
mlflow:
  tracking_uri: null
  experiment: st-beamsnet
tune:
  fold: Trajectory1
  n_trials: 3
  max_epochs: 3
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
simulate:
  n_missions: 9
  duration_s: 320.0
  imu_rate_hz: 100.0
  dvl_rate_hz: 1.0
  dt_s: 0.05
  leg_s:
  - 15.0
  - 100.0
  speed_levels_mps:
  - 1.5
  - 2.0
  - 2.3
  - 2.6
  p_speed_change:
  - 0.15
  - 0.75
  p_turn:
  - 0.3
  - 1.0
  turn_deg:
  - 30.0
  - 200.0
  arc_rate_rps: 0.03
  p_depth_change:
  - 0.0
  - 0.4
  depth_change_m:
  - 2.0
  - 15.0
  depth_m:
  - 4.0
  - 35.0
  yaw_rate_max_rps:
  - 0.2
  - 0.33
  heading_tau_s: 4.0
  yaw_rate_tau_s: 0.5
  speed_tau_s: 5.0
  accel_max_mps2: 0.15
  turn_speed_loss_s: 2.0
  pitch_max_deg:
  - 10.0
  - 20.0
  depth_band_m: 3.0
  pitch_wn_rps: 1.0
  pitch_zeta: 0.8
  roll_trim_deg:
  - -2.0
  - 0.5
  roll_per_yaw_rate_s: 0.22
  roll_per_yaw_accel_s2: -0.3
  roll_wn_rps: 2.5
  roll_zeta: 0.15
  sway_per_yaw_rate_m: 3.4
  heave_per_pitch_rate_m: 2.4
  wave_period_s:
  - 6.0
  - 40.0
  yaw_wave_rps: 0.004
  pitch_wave_deg: 0.3
  roll_wave_deg: 1.0
  roll_period_s:
  - 30.0
  - 200.0
  heave_wave_mps: 0.025
  heave_period_s:
  - 4.0
  - 8.0
  current_mps:
  - 0.1
  - 0.4
  current_drift_mps: 0.03
  current_period_s:
  - 300.0
  - 1500.0
  lat0_rad: 0.60898
  lon0_rad: 0.57334
  start_offset_m: 500.0
  earth_rotation: true
  acc_bias_mps2: 0.0005
  gyro_bias_rps: 5.0e-08
  acc_scale_factor: 0.0001
  gyro_scale_factor: 1.0e-05
  acc_noise_mps2:
  - 0.015
  - 0.022
  - 0.018
  gyro_noise_rps:
  - 0.0006
  - 0.00033
  - 0.00026
  noise_speed_mps: 2.0
  imu_decimals: 4
  dvl_noise_mps:
  - 0.005
  - 0.007
  - 0.007
layout:
  name: snapir
  format: csv
  mission: Trajectory{k}
  time_unit: s
  imu:
    file: IMU_trajectory{k}.csv
    time: Time [s]
    acc:
    - ACC X [m/s^2]
    - ACC Y [m/s^2]
    - ACC Z [m/s^2]
    acc_unit: m/s^2
    gyro:
    - GYRO X [rad/s]
    - GYRO Y [rad/s]
    - GYRO Z [rad/s]
    gyro_unit: rad/s
  dvl:
    file: DVL_trajectory{k}.csv
    time: Time [s]
    velocity:
    - DVL X [m/s]
    - DVL Y [m/s]
    - DVL Z [m/s]
    beams: []
    unit: m/s
    beam_theta_deg: 20.0
    rotation: []
  gt:
    file: GT_trajectory{k}.csv
    time: Time [s]
    position:
    - Longitude [rad]
    - Latitude [rad]
    - Altitude [m]
    position_unit: rad
    velocity:
    - V North [m/s]
    - V East [m/s]
    - V Down [m/s]
    velocity_unit: m/s
    attitude:
    - Roll [rad]
    - Pitch [rad]
    - Yaw [rad]
    attitude_unit: rad
  bag:
    imu: /imu/data
    dvl: /dvl/twist
    gt: /gt/odometry
    position: lon_lat_alt_rad
    receive_time: false
    t0_ns: 0
    yaw_min_rad: 0.0
