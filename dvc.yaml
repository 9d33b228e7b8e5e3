# Every stage runs on params.yaml (the composition of conf/); `dvc exp run -S key=value` recomposes it.
# A stage depends on the whole src/ subpackages it runs; tests/test_architecture.py checks that its deps
# cover every module its entry point imports and every file it reads.
vars:
  - CFG: --config-dir . --config-name params

stages:
  simulate:
    cmd: python -m pipeline.simulate ${CFG}
    deps:
      - pipeline/simulate.py
      - src/stbeamsnet/data
      - src/stbeamsnet/frames.py
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - seed
      - simulate
    outs:
      - ${paths.simulated}

  ingest:
    cmd: python -m pipeline.ingest ${CFG}
    deps:
      - ${data.raw_dir}
      - pipeline/ingest.py
      - src/stbeamsnet/data
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - ingest
      - layout
    outs:
      - ${paths.ingested}

  dataset:
    cmd: python -m pipeline.dataset ${CFG}
    deps:
      - ${paths.ingested}
      - pipeline/dataset.py
      - src/stbeamsnet/data
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - seed
      - dataset
      - outage
      - ingest.window
      - ingest.imu_rate_hz
    outs:
      - ${paths.dataset}

  split:
    cmd: python -m pipeline.split ${CFG}
    deps:
      - ${paths.dataset}
      - pipeline/split.py
      - src/stbeamsnet/data
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - split
      - dataset.train_on
    outs:
      - ${paths.split}

  train:                  # every fold's every run: the configured model's seeds and the paper setup's ("ST-BeamsNet
                          # (paper setup)": Table 1 and the paper's protocol), train.jobs of them side by side in one
                          # process; a run already trained resumes from its checkpoint (train.resume) instead
    cmd: python -m pipeline.train ${CFG} train.fold=all train.setup=both
    deps:
      - ${paths.dataset}
      - ${paths.split}
      - pipeline/train.py
      - src/stbeamsnet/data
      - src/stbeamsnet/model
      - src/stbeamsnet/evaluation
      - src/stbeamsnet/frames.py
      - src/stbeamsnet/recursion.py
      - src/stbeamsnet/names.py
      - src/stbeamsnet/plots.py
      - src/stbeamsnet/tracking.py
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - model
      - train.lr
      - train.batch_size
      - train.max_epochs
      - train.patience
      - train.target
      - train.fresh_noise
      - train.imu_intervals
      - train.optimizer
      - train.weight_decay
      - train.schedule
      - train.mirror
      - train.val_draws
      - train.ema_decay
      - train.rollout
      - train.rollout_s
      - train.rollout_weight
      - train.seeds
      - train.export
      - paper_setup
      - seed                  # the test noise draws
      - evaluate.noise_draws
      - evaluate.prior_epochs
      - dataset.train_on
      - dataset.noise
      - ingest.window
      - horizon
      - train.threads         # the summation order, so the last bits
    outs:
      - ${paths.models}:      # <fold>/<setup>seed<seed>/: best.ckpt, last.ckpt; model.ts and model.onnx (train.export)
          persist: true       # an interrupted run resumes from its last checkpoint (train.resume)
      - ${paths.forecasts}    # <fold>/seed<seed>.csv, paper_seed<seed>.csv: every method under every noise draw
      - ${paths.horizon}      # the same under long outages
      - ${paths.fold_metrics}:  # their metrics, and <run>.validation.json: the validation missions' scores
          cache: false

  evaluate:
    cmd: python -m pipeline.evaluate ${CFG}
    deps:
      - ${paths.forecasts}
      - ${paths.horizon}
      - ${paths.fold_metrics}   # the validation missions' scores (metrics.json's validation)
      - pipeline/evaluate.py
      - src/stbeamsnet/data
      - src/stbeamsnet/model
      - src/stbeamsnet/evaluation
      - src/stbeamsnet/frames.py
      - src/stbeamsnet/recursion.py
      - src/stbeamsnet/names.py
      - src/stbeamsnet/tracking.py
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - seed                  # the bootstrap's resamples
      - evaluate
      - split.test_missions
      - train.seeds
      - paper_setup.seeds
      - data.raw_dir          # simulated missions (raw_dir = paths.simulated) add the navigation-frame error
      - paths.simulated
    outs:
      - ${paths.predictions}
      - ${paths.horizon_metrics}:
          cache: false
    metrics:
      - ${paths.metrics}:
          cache: false

  navigate:               # the position through the long outages: the EKF aided by each method, against the GT position
    cmd: python -m pipeline.navigate ${CFG}
    deps:
      - ${paths.horizon}
      - ${paths.fold_metrics}   # each run's Kalman filter constants (<run>.validation.json)
      - ${paths.ingested}       # the GT position
      - ${paths.dataset}        # the IMU of every outage step
      - pipeline/navigate.py
      - src/stbeamsnet/navigation
      - src/stbeamsnet/evaluation
      - src/stbeamsnet/data
      - src/stbeamsnet/model
      - src/stbeamsnet/frames.py
      - src/stbeamsnet/recursion.py
      - src/stbeamsnet/names.py
      - src/stbeamsnet/tracking.py
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - navigate
      - horizon
      - split.test_missions
      - train.seeds
      - paper_setup.seeds
    metrics:
      - ${paths.navigation}:
          cache: false

  tune:                   # docs/tuning.md: a study inside tune.fold's training missions, scored once on its test mission
    cmd: python -m pipeline.tune ${CFG}
    deps:
      - ${paths.dataset}
      - ${paths.split}
      - ${paths.fold_metrics}/${tune.fold}/seed${train.seeds[0]}.json   # the configured model of the first seed and MA, to compare
      - pipeline/tune.py
      - src/stbeamsnet/tuning
      - src/stbeamsnet/data
      - src/stbeamsnet/model
      - src/stbeamsnet/evaluation
      - src/stbeamsnet/frames.py
      - src/stbeamsnet/recursion.py
      - src/stbeamsnet/names.py
      - src/stbeamsnet/plots.py
      - src/stbeamsnet/tracking.py
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - seed
      - tune
      - model
      - train.seeds.0         # trials train with the first seed
      - train.lr
      - train.batch_size
      - train.max_epochs
      - train.patience
      - train.target
      - train.fresh_noise
      - train.imu_intervals
      - train.optimizer
      - train.weight_decay
      - train.schedule
      - train.mirror
      - train.val_draws
      - train.ema_decay
      - train.rollout
      - train.rollout_s
      - train.rollout_weight
      - train.threads
      - dataset.train_on
      - dataset.noise
      - evaluate.noise_draws
      - ingest.window
    outs:
      - ${paths.tuning}/study.db:
          persist: true   # the study survives `dvc repro`: a rerun continues it
          cache: false
      - ${paths.tuning}/best_params.yaml:
          cache: false
      - ${paths.tuning}/trials.csv:
          cache: false
      - ${paths.tuning}/model:
          persist: true   # the tuned model's checkpoints: an interrupted final training resumes (train.resume)
    metrics:
      - ${paths.tuning}/summary.json:
          cache: false
    plots:
      - ${paths.figures}/tuning_history.png:
          cache: false
      - ${paths.figures}/tuning_importance.png:
          cache: false

  report:
    cmd: python -m pipeline.report ${CFG}
    deps:
      - ${paths.metrics}
      - ${paths.horizon_metrics}
      - ${paths.navigation}
      - ${paths.predictions}
      - ${paths.dataset}
      - ${paths.tuning}/summary.json        # the tune stage's outputs: the report comes last
      - ${paths.tuning}/best_params.yaml
      - ${paths.tuning}/trials.csv
      - ${paths.figures}/tuning_importance.png
      - ${paths.figures}/tuning_history.png
      - ${calibrate.out_json}               # python -m pipeline.calibrate writes it (committed): simulated vs real statistics
      - pipeline/report.py
      - src/stbeamsnet/reporting
      - src/stbeamsnet/evaluation
      - src/stbeamsnet/data
      - src/stbeamsnet/model
      - src/stbeamsnet/frames.py
      - src/stbeamsnet/names.py
      - src/stbeamsnet/plots.py
      - src/stbeamsnet/tracking.py
      - src/stbeamsnet/__init__.py
      - src/stbeamsnet/config.py
      - src/stbeamsnet/errors.py
      - src/stbeamsnet/io.py
      - pipeline/__init__.py
    params:
      - seed
      - profile_name
      - data.raw_dir
      - paths.simulated
      - model
      - train.lr
    outs:                 # cache: false, so the report is committed to git and readable on the forge; the
      - reports/report.md:  # self-contained HTML (its figures embedded, 2 MB) stays in DVC's cache
          cache: false
      - reports/report.html
      - reports/plots:
          cache: false
    metrics:
      - reports/comparison.json:
          cache: false
    plots:
      - ${paths.figures}/error_density.png:
          cache: false
      - ${paths.figures}/fold_improvement.png:
          cache: false
      - ${paths.figures}/horizon_rmse.png:
          cache: false
      - ${paths.figures}/outage_distance.png:
          cache: false
      - ${paths.figures}/reliability.png:
          cache: false
      - ${paths.figures}/navigation_error.png:
          cache: false
      - ${paths.figures}/navigation_plan.png:
          cache: false
      - ${paths.figures}/traces:
          cache: false

plots:                    # `dvc plots show`: the report's CSVs, beside its figures above
  - speed_error_density:
      title: Speed error density at the outage epochs (Fig. 4)
      template: linear
      x: error_mps
      y:
        reports/plots/error_density.csv: [st_beamsnet, ma]
      x_label: speed error |v_forecast| - |v_true| [m/s]
      y_label: probability density
  - outage_speed:
      title: Speed at the outage epochs of every test mission
      template: linear
      x: sample
      y:
        reports/plots/speed.csv: [truth, st_beamsnet, ma]
      x_label: scored outage epoch (test missions one after the other)
      y_label: speed [m/s]
  - horizon_rmse:
      title: Speed RMSE against the outage horizon (long outages of every test mission)
      template: linear
      x: horizon_s
      y:
        reports/plots/horizon_rmse.csv: [st_beamsnet, ma, oracle]
      x_label: time since the last DVL measurement [s]
      y_label: speed RMSE [m/s]
  - outage_distance:
      title: Along-track distance error at the end of an outage
      template: linear
      x: horizon_s
      y:
        reports/plots/outage_distance.csv: [st_beamsnet, ma, oracle]
      x_label: outage length [s]
      y_label: RMS along-track distance error [m]
  - navigation_error:
      title: Horizontal position error through the outages (the EKF aided by each method)
      template: linear
      x: horizon_s
      y:
        reports/plots/navigation_error.csv: [st_beamsnet, ma, ins, dvl]
      x_label: time since the last DVL measurement [s]
      y_label: RMS horizontal position error [m]
  - navigation_speed:
      title: Speed RMSE of the aided filters' velocity through the outages
      template: linear
      x: horizon_s
      y:
        reports/plots/navigation_speed.csv: [st_beamsnet_turn, st_beamsnet, ma, ins]
      x_label: time since the last DVL measurement [s]
      y_label: speed RMSE [m/s]
