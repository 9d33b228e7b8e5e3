"""The study's Optuna storage (SQLite file, journal file or an RDB URL such as PostgreSQL) and its name.

The study is named after everything that decides a trial's result (fold, space, data, settings), so a
rerun continues it and a change starts a new one. Optuna lacks two things added here: a heartbeat for
the journal file (its heartbeat, which fails the trials of dead processes, is for RDB storages only),
and a retry when processes create a new RDB storage's schema at the same moment (each of them creates
the tables and inserts the alembic version, and all but one fail on a UNIQUE constraint).
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import random
import re
import time
import warnings
from dataclasses import asdict, dataclass
from datetime import datetime
from pathlib import Path

import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages import JournalStorage, RetryHeartbeatStaleTrialCallback
from optuna.storages._heartbeat import BaseHeartbeat  # not exported by optuna.storages
from optuna.trial import TrialState

from stbeamsnet.errors import ConfigError
from stbeamsnet.io import digest
from stbeamsnet.model.settings import FUSED
from stbeamsnet.tuning.settings import Objective, TuneConfig

BEAT = "stbeamsnet:heartbeat"  # a journal trial's system attr: the time of its last heartbeat [s]


@contextlib.contextmanager
def quiet():
    """Silence Optuna's notes on its experimental heartbeat API."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        yield


def redact(url: str) -> str:
    return re.sub(r"//[^/@]*@", "//***@", url)


@dataclass(frozen=True)
class Storage:
    optuna: object  # the Optuna storage
    url: str  # what tune.storage resolved to, password hidden


class HeartbeatJournal(JournalStorage, BaseHeartbeat):
    """A journal storage with Optuna's heartbeat: each trial's last beat is a system attr."""

    def __init__(self, backend, heartbeat_s: int):
        super().__init__(backend)
        self.heartbeat_s = heartbeat_s
        with quiet():
            self.retry = RetryHeartbeatStaleTrialCallback()

    def record_heartbeat(self, trial_id: int) -> None:
        try:
            self.set_trial_system_attr(trial_id, BEAT, time.time())
        except UpdateFinishedTrialError:  # another process failed the trial meanwhile: run_trials handles it
            pass

    def _get_stale_trial_ids(self, study_id: int) -> list[int]:
        now = time.time()
        stale = []
        for t in self.get_all_trials(study_id, deepcopy=False, states=(TrialState.RUNNING,)):
            # A retry inherits the beats of the trial it replaces: it is alive from its own start on.
            last = max(t.system_attrs.get(BEAT, 0.0), (t.datetime_start or datetime.now()).timestamp())
            if now - last > 2 * self.heartbeat_s:
                stale.append(t._trial_id)
        return stale

    def get_heartbeat_interval(self) -> int:
        return self.heartbeat_s

    def get_heartbeat_stale_trial_callback(self):
        return self.retry


def _schema_race(err: Exception) -> bool:
    """Return True for the errors of two processes creating the same tables at once."""
    import sqlalchemy.exc

    text = str(err)
    return isinstance(err, sqlalchemy.exc.IntegrityError) or "already exists" in text


def _rdb(url: str, heartbeat_s: int, attempts: int = 5):
    from optuna.storages import RDBStorage

    timeout = {"timeout": 60} if url.startswith("sqlite") else {"connect_timeout": 5}
    for attempt in range(attempts):
        try:
            return RDBStorage(
                url,
                engine_kwargs={"connect_args": timeout},
                heartbeat_interval=heartbeat_s,
                grace_period=2 * heartbeat_s,
                heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback(),
            )
        except Exception as err:
            if not _schema_race(err) or attempt == attempts - 1:
                raise
            time.sleep(random.uniform(0.05, 0.5))  # the other process finishes the schema meanwhile


def open_storage(value: str | None, default: Path, heartbeat_s: int) -> Storage:
    """Return the storage of tune.storage: null the default SQLite file, a *.log path a journal file,
    another path an SQLite file, anything with :// an Optuna RDB URL; raise ConfigError if unreachable."""
    from optuna.storages.journal import JournalFileBackend, JournalFileSymlinkLock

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
    try:
        with quiet():
            if path is not None and path.suffix == ".log":
                # A lock left by a killed process is broken after max(heartbeat_s, 3) s (Optuna's default
                # is 30 s): sooner than the live trials' beats, blocked behind it, look late (2 x heartbeat_s).
                lock = JournalFileSymlinkLock(str(path), grace_period=max(heartbeat_s, 3))
                backend = JournalFileBackend(str(path), lock)
                return Storage(HeartbeatJournal(backend, heartbeat_s), f"journal file {path}")
            storage = _rdb(url, heartbeat_s)
    except Exception as err:  # noqa: BLE001 - a missing driver, a refused connection, a bad URL: all unreachable
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"tune.storage: cannot open {redact(url)} ({reason})") from None
    return Storage(storage, redact(url))


def ensure_default_study_file(path: Path) -> None:
    """Create an empty Optuna SQLite file at `path` when missing (the DVC out exists for any storage)."""
    if not Path(path).exists():
        _rdb(f"sqlite:///{Path(path).resolve()}", heartbeat_s=1)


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
            t.ema_decay,
            t.rollout,
            t.rollout_s,
            t.rollout_weight,
        ],
        "seed": objective.seed,
        "data": [digest(objective.train), digest(objective.val)],
        "stats": objective.stats,
    }
    key = hashlib.sha256(json.dumps(decides, sort_keys=True).encode()).hexdigest()[:10]
    return f"{tune.study_name}-{tune.fold}-{key}"


def open_study(storage: Storage, name: str, tune: TuneConfig) -> tuple[optuna.Study, bool]:
    """Return the study `name` in the storage, created on first use, and whether this call created it."""
    pruner = optuna.pruners.MedianPruner(
        n_startup_trials=tune.prune_startup_trials, n_warmup_steps=tune.prune_warmup_epochs
    )
    try:  # the storage creates a study once: of processes that try together, one gets it
        study = optuna.create_study(storage=storage.optuna, study_name=name, direction="minimize", pruner=pruner)
        return study, True
    except optuna.exceptions.DuplicatedStudyError:
        return optuna.load_study(storage=storage.optuna, study_name=name, pruner=pruner), False
