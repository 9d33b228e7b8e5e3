# Every stage runs on params.yaml (the composition of conf/); `dvc exp run -S key=value` recomposes it.
vars:
  - CFG: --config-dir . --config-name params

stages:
  simulate:
    cmd: python -m pipeline.simulate ${CFG}
    deps:
      - pipeline/simulate.py
      - src/stbeamsnet/simulate.py
      - src/stbeamsnet/rawlog.py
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
      - src/stbeamsnet/rawlog.py
    params:
      - ingest
    outs:
      - ${paths.ingested}

  dataset:
    cmd: python -m pipeline.dataset ${CFG}
    deps:
      - ${paths.ingested}
      - pipeline/dataset.py
      - src/stbeamsnet/windows.py
      - src/stbeamsnet/beams.py
    params:
      - seed
      - dataset
      - outage
      - ingest.window
    outs:
      - ${paths.dataset}

  split:
    cmd: python -m pipeline.split ${CFG}
    deps:
      - ${paths.dataset}
      - pipeline/split.py
      - src/stbeamsnet/splits.py
    params:
      - split
      - dataset.train_on
    outs:
      - ${paths.split}

  train:
    foreach: ${split.test_missions}
    do:
      cmd: python -m pipeline.train ${CFG} train.fold=${item}
      deps:
        - ${paths.dataset}
        - ${paths.split}
        - pipeline/train.py
        - src/stbeamsnet/experiment.py
        - src/stbeamsnet/training.py
        - src/stbeamsnet/model.py
        - src/stbeamsnet/blocks.py
        - src/stbeamsnet/baselines.py
      params:
        - seed
        - model
        - train.lr
        - train.batch_size
        - train.max_epochs
        - train.patience
        - train.target
        - dataset.train_on
      outs:
        - ${paths.models}/${item}
        - ${paths.predictions}/${item}.csv
        - ${paths.fold_metrics}/${item}.json:
            cache: false

  evaluate:
    cmd: python -m pipeline.evaluate ${CFG}
    deps:
      - ${paths.predictions}
      - pipeline/evaluate.py
      - src/stbeamsnet/metrics.py
    params:
      - split.test_missions
    metrics:
      - ${paths.metrics}:
          cache: false
