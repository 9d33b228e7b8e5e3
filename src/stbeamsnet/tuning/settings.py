"""The tune stage's settings, paths and what every trial trains on."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.split import Fold
from stbeamsnet.errors import ConfigError
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.names import run_name
from stbeamsnet.tuning.space import SpaceConfig


@dataclass(frozen=True)
class TuneConfig:
    fold: str = "Trajectory1"  # tune inside this fold's training missions
    n_trials: int = 6  # complete or pruned trials the study holds in total
    max_epochs: int = 3  # per trial; patience and batch size come from train.*
    storage: str | None = None  # null: <paths.tuning>/study.db; a *.log path: journal file; a URL
    study_name: str = "st-beamsnet"  # prefix; the rest of the name is the hash of what decides results
    tpe_startup_trials: int = 10  # random trials before TPE models the results
    prune_startup_trials: int = 2  # trials finished before any is pruned
    prune_warmup_epochs: int = 2  # epochs every trial gets before it may be pruned
    heartbeat_s: int = 10  # a trial silent for 2x this long is failed and retried
    worker: bool = False  # true: only run trials (an extra process on the study), write no outputs
    space: SpaceConfig = field(default_factory=SpaceConfig)


@dataclass(frozen=True)
class Objective:
    """What every trial trains on: the fold's fit and validation samples, never its test mission."""

    train: dict
    val: dict
    stats: dict
    model: ModelConfig  # the configured model: gamma and every key left out of the space
    train_cfg: TrainConfig  # batch size, patience, target, schedule; lr when the space leaves it out
    seed: int  # the training seed of every trial (the first of train.seeds)
    noise: NoiseConfig | None = None  # the unit under test: fresh training draws (train.fresh_noise), test draws
    draws: int = 1  # test noise draws of the held-out score (evaluate.noise_draws)
    draw_seed: int = 0  # their seed (the configuration's seed)

    @property
    def lengths(self) -> tuple[int, int]:
        """Return the IMU window and the number of past DVL vectors of the samples."""
        return self.train["imu"].shape[1], self.train["dvl_past"].shape[1]


@dataclass(frozen=True)
class TuningPaths:
    study: Path  # the default SQLite study (a DVC out, persisted)
    best_params: Path
    trials: Path
    summary: Path
    history_figure: Path
    importance_figure: Path
    model_dir: Path  # checkpoints of the tuned model
    fold_metrics: Path  # the train stage's metrics of the fold's first seed (configured model, MA)

    @classmethod
    def under(cls, tuning: Path, figures: Path, fold_metrics: Path, fold: str, seed: int) -> TuningPaths:
        """Return the stage's fixed paths."""
        tuning, figures = Path(tuning), Path(figures)
        return cls(
            tuning / "study.db",
            tuning / "best_params.yaml",
            tuning / "trials.csv",
            tuning / "summary.json",
            figures / "tuning_history.png",
            figures / "tuning_importance.png",
            tuning / "model",
            Path(fold_metrics) / fold / f"{run_name(seed)}.json",
        )


def pick_fold(folds: dict[str, Fold], name: str) -> Fold:
    """Return the fold named by tune.fold."""
    if name not in folds:
        raise ConfigError(f"tune.fold: {name} is not a fold (have: {', '.join(folds)})")
    return folds[name]


def check_settings(tune: TuneConfig) -> None:
    """Return None when the counts of tune.* are in range; raise ConfigError naming the key."""
    for key, low in (
        ("n_trials", 1),
        ("max_epochs", 1),
        ("heartbeat_s", 1),
        ("tpe_startup_trials", 0),
        ("prune_startup_trials", 0),
        ("prune_warmup_epochs", 0),
    ):
        if getattr(tune, key) < low:
            raise ConfigError(f"tune.{key} must be >= {low}, got {getattr(tune, key)}")
