"""The study's Optuna storage (SQLite file, journal file or an RDB URL) and its name.

The study is named after everything that decides a trial's result (fold, space, data, settings), so a
rerun continues it and a change starts a new one.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import re
import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

import optuna

from stbeamsnet.errors import ConfigError
from stbeamsnet.io import digest
from stbeamsnet.model.training import FUSED
from stbeamsnet.tuning.settings import Objective, TuneConfig


@contextlib.contextmanager
def quiet():
    """Silence Optuna's notes on the experimental heartbeat API and on asking without Study.optimize."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used")
        yield


def redact(url: str) -> str:
    return re.sub(r"//[^/@]*@", "//***@", url)


@dataclass(frozen=True)
class Storage:
    optuna: object  # the Optuna storage
    url: str  # what tune.storage resolved to, password hidden
    lock: Path  # the file that serialises claims of the processes on this machine


def open_storage(value: str | None, default: Path, heartbeat_s: int) -> Storage:
    """Return the storage of tune.storage: null the default SQLite file, a *.log path a journal file,
    another path an SQLite file, anything with :// an Optuna RDB URL; raise ConfigError if unreachable."""
    from optuna.storages import JournalStorage, RDBStorage, RetryHeartbeatStaleTrialCallback
    from optuna.storages.journal import JournalFileBackend

    if value is not None and not value.strip():
        raise ConfigError("tune.storage: empty; null for the default study file, a path or an Optuna URL")
    default = Path(default).resolve()
    default.parent.mkdir(parents=True, exist_ok=True)
    path = default if value is None else (None if "://" in value else Path(value).resolve())
    url = f"sqlite:///{path}" if path is not None else value
    if url.startswith("sqlite:///"):
        path = Path(url[len("sqlite:///") :])
    if path is not None and not path.parent.is_dir():
        raise ConfigError(f"tune.storage: folder {path.parent} does not exist")
    lock = Path(f"{path}.claim") if path is not None else default.parent / "study.claim"
    try:
        with quiet():
            if path is not None and path.suffix == ".log":
                return Storage(JournalStorage(JournalFileBackend(str(path))), f"journal file {path}", lock)
            timeout = {"timeout": 60} if url.startswith("sqlite") else {"connect_timeout": 5}
            storage = RDBStorage(
                url,
                engine_kwargs={"connect_args": timeout},
                heartbeat_interval=heartbeat_s,
                grace_period=2 * heartbeat_s,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(),
            )
    except Exception as err:  # noqa: BLE001 - a missing driver, a refused connection, a bad URL: all unreachable
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"tune.storage: cannot open {redact(url)} ({reason})") from None
    return Storage(storage, redact(url), lock)


def ensure_default_study_file(path: Path) -> None:
    """Create an empty Optuna SQLite file at `path` when missing (the DVC out exists for any storage)."""
    if not Path(path).exists():
        optuna.storages.RDBStorage(f"sqlite:///{Path(path).resolve()}")


def study_name(tune: TuneConfig, objective: Objective) -> str:
    """Return `<tune.study_name>-<fold>-<hash>`: the hash of all that decides a trial's result."""
    t = objective.train_cfg
    fixed = {k: v for k, v in asdict(objective.model).items() if getattr(tune.space, k, None) is None}
    decides = {
        "fold": tune.fold,
        "space": asdict(tune.space),
        "max_epochs": tune.max_epochs,
        "prune": [tune.prune_startup_trials, tune.prune_warmup_epochs],
        "model": fixed,
        "train": [
            None if tune.space.lr else t.lr,
            t.batch_size,
            t.patience,
            t.target,
            FUSED,
            t.optimizer,
            t.weight_decay,
            t.schedule,
            t.fresh_noise,
            t.imu_intervals,
            t.mirror,
            t.val_draws,
        ],
        "seed": objective.seed,
        "data": [digest(objective.train), digest(objective.val)],
        "stats": objective.stats,
    }
    key = hashlib.sha256(json.dumps(decides, sort_keys=True).encode()).hexdigest()[:10]
    return f"{tune.study_name}-{tune.fold}-{key}"


@contextlib.contextmanager
def claim_lock(path: Path):
    """Hold an exclusive lock on `path` for the block (released by the kernel if the process dies)."""
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def open_study(storage: Storage, name: str, tune: TuneConfig) -> optuna.Study:
    """Return the study `name` in the storage, created on first use."""
    pruner = optuna.pruners.MedianPruner(
        n_startup_trials=tune.prune_startup_trials, n_warmup_steps=tune.prune_warmup_epochs
    )
    with claim_lock(storage.lock):
        return optuna.create_study(
            storage=storage.optuna, study_name=name, direction="minimize", pruner=pruner, load_if_exists=True
        )
