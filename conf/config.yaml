# The Hydra tree is the one source of truth for parameters. `params.yaml` is its composition
# (python -m stbeamsnet.config, or `dvc exp run -S key=value`); a test keeps them equal. Every key of
# every section is set here (a dataclass refuses a missing one) and a test keeps the dataclass defaults equal.
defaults:
  - _self_
  - simulate: snapir      # conf/simulate/snapir.yaml: every simulator parameter
  - layout: snapir        # conf/layout/snapir.yaml: the raw logs' files, columns, units and frames
  - profile: default

seed: 42
profile_name: default     # set by the chosen conf/profile/<name>.yaml

data:
  raw_dir: data/raw       # a folder of TrajectoryK/ missions; ../shared/data/snapir-akit for the real logs

paths:
  simulated: data/raw
  ingested: data/ingested
  dataset: data/dataset
  split: data/split
  models: models
  forecasts: reports/forecasts          # <fold>/seed<seed>.csv: a train entry's forecasts under every noise draw
  predictions: reports/predictions      # <fold>.csv: the paper's protocol (draw 0), every method (evaluate)
  metrics: reports/metrics.json
  fold_metrics: reports/fold_metrics
  horizon: reports/horizon              # <fold>.csv: forecasts of each test mission under long outages
  horizon_metrics: reports/horizon.json # RMSE and distance error against the outage horizon
  navigation: reports/navigation.json   # the position through those outages, each method's EKF (navigate)
  tuning: reports/tuning
  figures: reports/figures

calibrate:                # python -m pipeline.calibrate: simulated vs real statistics
  real_dir: ../shared/data/snapir-akit
  sim_dir: null           # null: simulate the current simulate.* into a temporary folder
  out_json: reports/calibration.json
  out_md: reports/calibration.md

ingest:                   # every threshold passes the nine real Snapir logs
  window: 100             # IMU samples per DVL interval at imu_rate_hz: the DVL rate the model forecasts at (1 Hz)
  imu_rate_hz: 100.0      # the model's IMU rate; a log at another rate is resampled to it (data/resample.py)
  imu_rate_range_hz: [40.0, 1000.0]   # IMU logs outside are refused
  max_dvl_rate_hz: 10.0   # a DVL at m = 1, 2, ... times the model's rate, up to this, is forecast at its own rate
  max_imu_gap_s: 0.05     # a longer hole in the IMU clock is refused; shorter ones are interpolated
  min_epochs: 10          # a mission with fewer DVL epochs is refused
  window_tolerance: 0.2   # raw IMU samples per DVL interval may differ from window by this fraction
  time_tol_s: 1.0e-6      # round-off allowed when DVL epochs are compared with the IMU and GT spans
  acc_norm_range_mps2: [8.8, 10.8]    # mean |ACC| is ~g at sea; ~1 means g, ~1000 mg
  gyro_max_radps: 5.0     # no AUV turns faster; a larger rate means deg/s
  speed_max_mps: 10.0     # no AUV is faster; a larger DVL or GT speed means cm/s or mm/s
  # Invalid DVL epochs are real outages (never a target, a past vector or scored); largest on the real logs in ()
  invalid_dvl: mask       # mask: the dataset stage drops the windows that need them; refuse: the mission is refused
  dvl_sentinels_mps: [-32.768, -32768.0]  # invalid-measurement values of DVL outputs (RDI PD0/PD4/PD6: -32768 mm/s)
  dvl_sentinel_tol_mps: 0.0005        # a component this close to a sentinel is the sentinel
  dvl_zero_mps: 0.01      # |DVL| below this while the GT speed exceeds moving_speed_mps is a zero report (real: 0.83 min)
  moving_speed_mps: 0.3
  dvl_max_jump_mps: 1.5   # change per epoch from the last valid epoch that no vehicle makes (real: 0.79)
  max_stale_s: 3.0        # a DVL vector repeated exactly for this long is a stale output (real: never repeated)
  # A DVL step bias (data/innovation.py): a valid vector the IMU-propagated velocity disagrees with, masked as "bias"
  bias_alpha: 1.0e-6      # false alarms per epoch of the chi-square test (3 dof: limit 30.7; real: 21.6 at most); 0: no test
  bias_r_mps: [0.03, 0.04, 0.03]          # the DVL vector's noise std per axis (R)
  bias_q_mps: [0.02, 0.03, 0.02]          # the IMU propagation's error std per DVL interval, per axis (q)
  bias_turn_mps_per_rad: [0.2, 0.6, 0.6]  # more of it per radian turned in the interval (real logs err most in turns)
  bias_accel_mps2: 0.02   # an acceleration error that persists through an outage: m intervals add m^2 (accel dt)^2
  bias_confirm: 3         # vectors, the failed one included, that must follow one offset before it is a bias (>= 2)
  bias_tau_s: 30.0        # the levelling filter's time constant, as dataset.levelling.tau_s
  bias_axes: []           # the IMU axes' signs against the DVL's; []: per mission, the pattern that predicts best (Snapir: [1, -1, 1])
  bias_lag_s: null        # the DVL's lead over the IMU clock [s]; null: per mission, the best of 0, 0.1 .. 1 (Snapir: 0.3 .. 0.7; simulated: 0)
  # Faulty IMU channels refuse the mission, naming the file, the channel and the lines
  max_frozen_s: 2.0       # a channel exactly constant for longer is frozen (real: 0.29 s)
  max_saturated_s: 0.2    # a channel at exactly its extreme value for longer in all is saturated (real: 0.03 s)
  acc_norm_interval_range_mps2: [8.0, 11.6]  # mean |ACC| over every DVL interval, around gravity (real: 9.06 .. 10.77)
  gyro_gt_ratio_range: [0.1, 10.0]    # RMS gyro over RMS GT attitude rate, per axis and window (real: 0.69 .. 1.83; simulated: to 3.1); deg/s: ~57
  gyro_gt_window_s: 60.0  # length of the windows the gyro-GT ratio is checked over
  min_gt_rate_radps: 0.005            # below this RMS GT rate in a window the ratio is noise and is not checked

dataset:
  n_past: 3               # n previous measured DVL vectors fed to every method
  imu_intervals: 4        # DVL intervals of IMU each sample holds (a model uses the newest train.imu_intervals)
  train_on: all           # all: every epoch with n measured predecessors; outage: only outage epochs
  noise:                  # unit-under-test DVL error, applied per beam (paper, Sec. Dataset)
    theta_deg: 20.0       # beam tilt of the "x" configuration
    scale_factor: 0.007   # 0.7 %
    bias_mps: 0.0001
    std_mps: 0.042
  levelling:              # the levelled acceleration f + g_b (data/levelling.py): IMU channels 6..8 of every sample
    tau_s: 30.0           # the gravity estimate's pull towards the accelerometer [s]
    dvl_age_s: ${horizon.max_s}   # the filter's transport term uses DVL vectors this many epochs old: none from an outage scored
    axes: []              # signs of the IMU x, y, z against the DVL's; []: chosen from the measured DVL (Snapir: [1, -1, 1])

outage:
  period_s: 4             # the DVL vector is removed every period_s seconds
  length_s: 1             # consecutive missing epochs per outage (the paper: 1); longer ones are forecast
                          # recursively, each method's forecasts fed back as its history

horizon:                  # long outages of every test mission, scored per step (train, evaluate, navigate, report)
  max_s: 60               # outage length [DVL epochs = s at 1 Hz]; one starts every max_s + dataset.n_past epochs

navigate:                 # the vehicle's position through those outages, an EKF aided by each method (navigate stage)
  outage_s: [10, 30, 60]  # outage lengths scored: the first that many seconds of each long outage (<= horizon.max_s)
  max_clock_offset_s: 3.0  # the GT read up to this much later or earlier than the DVL's clock (navigation/clocks.py)
  adaptive: true          # an aided filter's covariance times its innovations' mean NIS / 3, at least 1 (navigation/ekf.py)

split:
  test_missions: [Trajectory1, Trajectory2, Trajectory3, Trajectory4, Trajectory5, Trajectory6, Trajectory7, Trajectory8, Trajectory9]
  n_val: 2                # validation missions (early stopping, calibration), taken from the training missions: two, so that
                          # how much missions differ can be told (navigation/consistency.py, between_missions_factor)

model:                    # Table 1's block layout, sized for the 20-minute budget (docs/verdict.md); paper_setup keeps Table 1
  alpha: 2
  beta: 1
  gamma: 10               # patch size of the IMU branch: 40 tokens per 400 samples instead of 399
  D: 64
  h: 8
  ffe: 128
  b: 2
  k: 3
  dvl_gamma: 1            # patch size of the DVL branch (Table 1's gamma serves both)
  integrals: true         # add each IMU channel's integral to the target epoch (velocity, attitude increments)
  rotation: true          # add gyro x mean past DVL vector products: the transport acceleration -omega x v
  levelled: true          # take the levelled acceleration (dataset.levelling) as IMU channels; false: the 6 raw ones

train:
  fold: all               # a test mission, or all (Hydra sweeps); DVC runs one stage per fold x seed
  seeds: [42, 43, 44]     # a model per seed; st_beamsnet_ens is the mean of their forecasts
  seed: null              # the one seed of seeds a process trains (each DVC entry's); null: every seed
  export: first           # which seeds export the onboard model (model.ts, model.onnx, the MLflow model): first | every | none
  setup: configured       # configured: model.* and train.*; paper: paper_setup.*; both (the train stage): each in turn
  lr: 0.001               # peak learning rate
  batch_size: 64
  max_epochs: 5           # the one-cycle schedule's length, cut for the 20-minute default run (profile=full: 16)
  patience: 5             # early stopping on the validation loss (= max_epochs: none; the best validation epoch is kept)
  threads: 1              # torch threads of each training run: on 2 cores two one-thread runs side by side train
                          # 1.7 x the samples/s of one two-thread run (benchmarks/speed.py)
  jobs: 2                 # training runs of one process side by side (the fold's seeds and setups), forked
  resume: true            # continue an interrupted fold from its last checkpoint
  target: blended         # what the network regresses: propagated (v - the past vectors dead-reckoned to t_k by the
                          # levelled acceleration and the transport term, docs/verdict.md "Dead reckoning from the past
                          # vectors"), blended (the share of the way from MA of the past to them that fits the fit
                          # samples best), residual (v - MA of the past), velocity, or ridge: the residual less a ridge
                          # regression on the IMU channels' interval means and the past vectors (worse than MA on the
                          # real Trajectory9, docs/verdict.md "A linear part in closed form")
  fresh_noise: true       # a fresh DVL noise draw on the fit samples' past vectors every epoch
  imu_intervals: 4        # DVL intervals of IMU the network sees, the newest ones (the paper: 1): the whole DVL history
  optimizer: adamw        # adam | adamw
  weight_decay: 0.01
  schedule: onecycle      # constant | onecycle | cosine, over max_epochs
  mirror: false           # also train on every fit sample reflected across the vehicle's x-z plane
  val_draws: 3            # validation under this many noise draws (the dataset's, then fixed fresh ones)
  ema_decay: 0.98         # validate, keep and forecast the weights' moving average over the last ~50 steps (0: off)
  rollout: 0.1            # share of fit samples fed, from the 2nd epoch on, the model's own recursive forecasts as past vectors
  rollout_s: 30           # the length of those rollouts' outages [epochs]: chosen by validation at 30 (docs/verdict.md)
  rollout_weight: 0.5     # the loss weight of a rolled-out sample (a measured one's: 1): its target is several measured ones'

paper_setup:              # "ST-BeamsNet (paper setup)": the paper's model and protocol, a row beside the configured one
  seeds: [42]
  model: {alpha: 2, beta: 1, gamma: 1, D: 128, h: 8, ffe: 256, b: 2, k: 3, dvl_gamma: 1, integrals: false, rotation: false, levelled: false}   # Table 1
  train: {lr: 0.001, batch_size: 64, max_epochs: 5, patience: 5, target: residual, fresh_noise: false,
          imu_intervals: 1, optimizer: adam, weight_decay: 0.0, schedule: constant, mirror: false,
          val_draws: 1, ema_decay: 0.0, rollout: 0.0, export: none}   # a reproduction row: the configured model is the one to fly;
                          # the configured model's budget (max_epochs, patience), so that the two rows compare like with like

evaluate:
  noise_draws: 5          # test DVL noise realisations per outage epoch; draw 0 is the dataset's (the paper's protocol)
  bootstrap: 2000         # cluster-bootstrap resamples of every confidence interval
  block_epochs: 10        # a fold's CIs resample blocks of this many consecutive outage epochs
  prior_epochs: 10        # nu0: a mission's one-step errors before an outage rescale its sigmas, against a prior worth
                          # this many epochs (evaluation/adaptive.py; chosen by validation); null: the fold's scales alone

holdout:                  # `make holdout` after `make repro`: the frozen configuration scored, once, on missions no choice has seen
  seed: 3047              # the hold-out's simulate seed: a fresh one for every new configuration; never tuned on (a
                          # section of its own, not simulate.*: changing it changes no DVC stage's params)
  n_missions: 9           # simulated with simulate.* and this seed, named Holdout1..N (as many as the folds)
  dir: data/holdout       # raw/ (the simulator's layout), ingested/, dataset/
  out_md: reports/holdout.md
  out_json: reports/holdout.json

mlflow:
  tracking_uri: null      # null: sqlite:///<repo>/mlflow.db
  experiment: st-beamsnet

tune:                     # docs/tuning.md
  fold: Trajectory1       # tune inside this fold's training missions (fit + validation); its test mission scores once
  n_trials: 6             # complete or pruned trials the study holds in total; raising it continues the study
  max_epochs: 3           # per trial (patience and batch size from train.*)
  storage: null           # null: ${paths.tuning}/study.db; a *.log path: journal file; or an Optuna URL (postgresql+psycopg://...)
  study_name: st-beamsnet # prefix; the rest is fold + hash of what decides a trial (space, data, settings)
  tpe_startup_trials: 10  # random trials before TPE models the results
  prune_startup_trials: 2 # trials finished before any is pruned (median rule)
  prune_warmup_epochs: 2  # epochs every trial gets before it may be pruned
  heartbeat_s: 10         # a trial silent for 2x this long (its process or machine died) is failed and retried
  worker: false           # true: an extra process that only runs trials of the study
  space:                  # [low, high] ranges for alpha, beta, b, k, lr (log); choices for D, h, ffe; null: keep model.*
    alpha: [1, 3]         # capped to the patches of the DVL branch (n_past vectors)
    beta: [1, 2]          # capped at the trial's alpha
    D: [32, 64, 128]
    h: [2, 4, 8]          # only divisors of the trial's D are drawn
    ffe: [64, 128, 256]
    b: [1, 3]
    k: [1, 4]
    lr: [0.0003, 0.003]

hydra:
  job:
    chdir: false
  run:
    dir: outputs/runs/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: outputs/multirun/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra:job.num}
