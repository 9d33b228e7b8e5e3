"""The training settings (train.*) and their checks, apart from the training itself (training.py): a stage checks its
configuration before it pays Lightning's import (`python -m pipeline.train train.export=last` fails in 3.9 s instead
of 7.5 s)."""

from __future__ import annotations

from dataclasses import dataclass

from stbeamsnet.errors import ConfigError

# Fused: one kernel updates every parameter, the same Adam(W) rule as the per-tensor loop but not the
# same last bits; benchmarks/speed.py measures the step faster with it. Part of every run's fingerprint.
FUSED = True

OPTIMIZERS = ("adam", "adamw")
SCHEDULES = ("constant", "onecycle", "cosine")
# Which seeds write model.ts and model.onnx and register the MLflow model. The ONNX export alone took
# 5.5 to 7.5 s of a 25 s entry; one onboard model per fold is what a vehicle or a server takes.
EXPORTS = ("first", "every", "none")
SETUPS = ("configured", "paper", "both")


@dataclass(frozen=True)
class TrainConfig:
    fold: str = "all"  # a test mission, or all
    seeds: tuple[int, ...] = (42, 43, 44)  # one model per seed; their mean forecast is the ensemble
    seed: int | None = None  # the one seed of seeds this process trains (train.seed=N); None: every seed
    export: str = "first"  # which seeds export the onboard model: first | every | none
    setup: str = "configured"  # configured: model.* and train.*; paper: paper_setup.* (the paper's row); both
    lr: float = 1e-3  # peak learning rate
    batch_size: int = 64
    max_epochs: int = 5
    patience: int = 5  # epochs without a better validation loss before stopping
    threads: int = 1  # torch intra-op threads (CPU) of each training run
    jobs: int = 2  # training runs of one process side by side (evaluation/entries.py)
    resume: bool = True  # continue an interrupted fold from its last checkpoint
    target: str = "blended"  # propagated: v - the past vectors carried to t_k (reckoning.py), normalised;
    # blended: the share of the way from MA(past) to them that fits the fit samples; residual: v - MA(past); ridge:
    # that less a ridge regression; velocity: v
    fresh_noise: bool = True  # a fresh DVL noise draw on the fit samples' past vectors every epoch
    imu_intervals: int = 4  # DVL intervals of IMU the network sees, the newest ones (the paper: 1)
    optimizer: str = "adamw"  # adam | adamw
    weight_decay: float = 0.01  # AdamW's decoupled weight decay (adam: L2 in the gradient)
    schedule: str = "onecycle"  # constant | onecycle | cosine, over max_epochs
    mirror: bool = False  # also train on every fit sample reflected across the vehicle's x-z plane
    val_draws: int = 3  # validation under this many noise draws (the dataset's, then fixed fresh ones)
    ema_decay: float = 0.98  # > 0: validate, keep and forecast with the exponential moving average of the weights
    rollout: float = 0.1  # share of the fit samples whose past vectors are the model's own recursive forecasts
    rollout_s: int = 30  # length of the outages those rollouts cut [DVL epochs]
    rollout_weight: float = 0.5  # the loss weight of a rolled-out sample against a measured one's 1


def check_train(cfg: TrainConfig) -> None:
    """Raise ConfigError naming the train.* key whose value no training can use."""
    if cfg.optimizer not in OPTIMIZERS:
        raise ConfigError(f"train.optimizer must be one of {', '.join(OPTIMIZERS)}, got {cfg.optimizer!r}")
    if cfg.schedule not in SCHEDULES:
        raise ConfigError(f"train.schedule must be one of {', '.join(SCHEDULES)}, got {cfg.schedule!r}")
    if cfg.setup not in SETUPS:
        raise ConfigError(f"train.setup must be one of {', '.join(SETUPS)}, got {cfg.setup!r}")
    if not cfg.seeds or len(set(cfg.seeds)) != len(cfg.seeds):
        raise ConfigError(f"train.seeds must be a list of distinct seeds, got {list(cfg.seeds)}")
    if cfg.seed is not None and cfg.seed not in cfg.seeds:
        raise ConfigError(f"train.seed must be one of the seeds ({list(cfg.seeds)}), got {cfg.seed}")
    if cfg.export not in EXPORTS:
        raise ConfigError(f"train.export must be one of {', '.join(EXPORTS)}, got {cfg.export!r}")
    for key in ("batch_size", "max_epochs", "patience", "threads", "jobs", "imu_intervals", "val_draws", "rollout_s"):
        if getattr(cfg, key) < 1:
            raise ConfigError(f"train.{key} must be >= 1, got {getattr(cfg, key)}")
    if not 0 <= cfg.ema_decay < 1:
        raise ConfigError(f"train.ema_decay must be in [0, 1), got {cfg.ema_decay}")
    if not 0 <= cfg.rollout <= 1:
        raise ConfigError(f"train.rollout must be in [0, 1], got {cfg.rollout}")
    if cfg.rollout_weight <= 0:
        raise ConfigError(f"train.rollout_weight must be > 0, got {cfg.rollout_weight}")
    if cfg.lr <= 0 or cfg.weight_decay < 0:
        raise ConfigError(f"train.lr must be > 0 and train.weight_decay >= 0, got {cfg.lr} and {cfg.weight_decay}")


def exports(cfg: TrainConfig, seed: int) -> bool:
    """Return True if the model of `seed` writes the onboard exports: every seed, the first of seeds, or none."""
    return cfg.export == "every" or (cfg.export == "first" and seed == cfg.seeds[0])
