"""Optuna study of the ST-BeamsNet hyper-parameters inside one fold's training missions.

Protocol (docs/tuning.md): a trial trains on the fold's fit missions and is scored by its best
validation loss on the fold's validation missions; the study is handed those samples only. The test
mission is read afterwards, once, to score the best configuration beside the configured model and MA.

The study lives in an Optuna storage (an SQLite file by default) and is named after everything that
decides a trial's result (fold, space, data, settings), so a rerun continues it and a change starts a
new one. Trials are claimed one at a time, so several processes on one study run exactly n_trials
between them; a trial whose process died is failed and re-queued with the same parameters.
"""
from __future__ import annotations

import contextlib
import fcntl
import hashlib
import json
import math
import os
import re
import socket
import threading
import time
import warnings
from dataclasses import asdict, dataclass, field, replace
from datetime import datetime
from pathlib import Path

import lightning as L
import numpy as np
import optuna
import pandas as pd
import yaml
from optuna.trial import TrialState
from optuna_integration import PyTorchLightningPruningCallback

from stbeamsnet import tracking
from stbeamsnet.config import ConfigError
from stbeamsnet.experiment import MODEL, method_forecasts, predictions_table, table_metrics
from stbeamsnet.io import atomic_file, read_json, write_json
from stbeamsnet.model import ModelConfig, check_config
from stbeamsnet.splits import Fold
from stbeamsnet.training import OPTIMIZER, TrainConfig, fit

KEYS = ("alpha", "beta", "D", "h", "ffe", "b", "k", "lr")   # the order in which a trial draws them
RANGES = ("alpha", "beta", "b", "k", "lr")                  # [low, high]; the others list choices
PARAMS, WORKER, RUN, SURPLUS = "params", "worker", "mlflow_run", "surplus"   # trial user attrs
CLAIM_GRACE_S = 60          # a running trial without a worker after this long was killed while claimed


@dataclass(frozen=True)
class SpaceConfig:
    """Where each key is searched; a key set to null keeps its model.* (train.lr) value."""
    alpha: tuple[int, ...] | None = (1, 3)         # [low, high], capped to the DVL branch's patches
    beta: tuple[int, ...] | None = (1, 2)          # [low, high], capped at the trial's alpha
    D: tuple[int, ...] | None = (32, 64, 128)      # choices
    h: tuple[int, ...] | None = (2, 4, 8)          # choices; only divisors of the trial's D are drawn
    ffe: tuple[int, ...] | None = (64, 128, 256)   # choices
    b: tuple[int, ...] | None = (1, 3)             # [low, high]
    k: tuple[int, ...] | None = (1, 4)             # [low, high]
    lr: tuple[float, ...] | None = (3e-4, 3e-3)    # [low, high], log-uniform


@dataclass(frozen=True)
class TuneConfig:
    fold: str = "Trajectory1"      # tune inside this fold's training missions
    n_trials: int = 6              # finished trials the study holds in total (complete, pruned, failed)
    max_epochs: int = 8            # per trial; patience and batch size come from train.*
    storage: str | None = None     # null: <paths.tuning>/study.db; a *.log path: journal file; a URL
    study_name: str = "st-beamsnet"  # prefix; the rest of the name is the hash of what decides results
    tpe_startup_trials: int = 10   # random trials before TPE models the results
    prune_startup_trials: int = 2  # trials finished before any is pruned
    prune_warmup_epochs: int = 2   # epochs every trial gets before it may be pruned
    heartbeat_s: int = 10          # SQL storages: a trial silent for 2x this long is failed and retried
    worker: bool = False           # true: only run trials (an extra process on the study), write no outputs
    space: SpaceConfig = field(default_factory=SpaceConfig)


@dataclass(frozen=True)
class Objective:
    """What every trial trains on: the fold's fit and validation samples, never its test mission."""
    train: dict
    val: dict
    stats: dict
    model: ModelConfig       # the configured model: gamma and every key left out of the space
    train_cfg: TrainConfig   # batch size, patience, target; lr when the space leaves it out
    seed: int

    @property
    def lengths(self) -> tuple[int, int]:
        """Return the IMU window and the number of past DVL vectors of the samples."""
        return self.train["imu"].shape[1], self.train["dvl_past"].shape[1]


@dataclass(frozen=True)
class TuningPaths:
    study: Path            # the default SQLite study (a DVC out, persisted)
    best_params: Path
    trials: Path
    summary: Path
    history_figure: Path
    importance_figure: Path
    model_dir: Path        # checkpoints of the tuned model
    fold_metrics: Path     # the train stage's metrics of the fold (configured model, MA)

    @classmethod
    def under(cls, tuning: Path, figures: Path, models: Path, fold_metrics: Path, fold: str) -> "TuningPaths":
        """Return the stage's fixed paths."""
        tuning, figures = Path(tuning), Path(figures)
        return cls(tuning / "study.db", tuning / "best_params.yaml", tuning / "trials.csv", tuning / "summary.json",
                   figures / "tuning_history.png", figures / "tuning_importance.png", Path(models) / "tuned",
                   Path(fold_metrics) / f"{fold}.json")


# --- the search space ------------------------------------------------------------------------------

def pick_fold(folds: dict[str, Fold], name: str) -> Fold:
    """Return the fold named by tune.fold."""
    if name not in folds:
        raise ConfigError(f"tune.fold: {name} is not a fold (have: {', '.join(folds)})")
    return folds[name]


def check_settings(tune: TuneConfig) -> None:
    """Return None when the counts of tune.* are in range; raise ConfigError naming the key."""
    for key, low in (("n_trials", 1), ("max_epochs", 1), ("heartbeat_s", 1), ("tpe_startup_trials", 0),
                     ("prune_startup_trials", 0), ("prune_warmup_epochs", 0)):
        if getattr(tune, key) < low:
            raise ConfigError(f"tune.{key} must be >= {low}, got {getattr(tune, key)}")


def _patches(length: int, gamma: int) -> int:
    return -(-length // gamma)


def alpha_bounds(space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int) -> tuple[int, int]:
    """Return the alpha range every trial may draw: fits both branches and leaves room for beta."""
    cap = min(_patches(imu_len, base.gamma), _patches(dvl_len, base.gamma))
    beta_low = space.beta[0] if space.beta else base.beta
    low, high = space.alpha if space.alpha else (base.alpha, base.alpha)
    return max(low, beta_low), min(high, cap)


def _h_name(space: SpaceConfig, D: int) -> str:
    # Optuna keeps one set of choices per parameter name, so h gets a name per D only when the
    # divisors differ between the D choices (never for powers of two).
    subsets = {tuple(h for h in space.h if d % h == 0) for d in (space.D or ())}
    return "h" if len(subsets) <= 1 else f"h|D={D}"


def check_space(space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int) -> None:
    """Return None when every draw of `space` builds a model; raise ConfigError naming the key."""
    values = asdict(space)
    if all(v is None for v in values.values()):
        raise ConfigError(f"tune.space: empty; give a range or choices for at least one of {', '.join(KEYS)}")
    for key, v in values.items():
        if v is None:
            continue
        if not v:
            raise ConfigError(f"tune.space.{key}: empty list")
        if key in RANGES and (len(v) != 2 or v[0] > v[1]):
            raise ConfigError(f"tune.space.{key}: expected [low, high] with low <= high, got {list(v)}")
        if min(v) <= 0:
            raise ConfigError(f"tune.space.{key}: values must be positive, got {list(v)}")
    low, high = alpha_bounds(space, base, imu_len, dvl_len)
    beta_low = space.beta[0] if space.beta else base.beta
    if space.alpha is None and beta_low > base.alpha:
        raise ConfigError(f"tune.space.beta: starts at {beta_low}, above model.alpha={base.alpha}")
    if low > high:
        cap = min(_patches(imu_len, base.gamma), _patches(dvl_len, base.gamma))
        raise ConfigError(f"tune.space.alpha: no kernel fits: the DVL branch has {cap} patches ({dvl_len} vectors, "
                          f"model.gamma={base.gamma}) and beta starts at {beta_low}")
    heads = space.h or (base.h,)
    for D in space.D or (base.D,):
        if not any(D % h == 0 for h in heads):
            raise ConfigError(f"tune.space.h: no choice in {list(heads)} divides model.D={D}")
    # One valid draw checks the keys the space leaves fixed (gamma, ...).
    D = (space.D or (base.D,))[0]
    first = {"alpha": low, "beta": beta_low, "D": D, "h": next(h for h in heads if D % h == 0)}
    first.update({k: getattr(space, k)[0] for k in ("ffe", "b", "k") if getattr(space, k)})
    check_config(replace(base, **first), imu_len, dvl_len)


def suggest(trial, space: SpaceConfig, base: ModelConfig, base_lr: float, imu_len: int,
            dvl_len: int) -> tuple[ModelConfig, float]:
    """Return the trial's model and learning rate, each key drawn from what the earlier keys allow."""
    a_low, a_high = alpha_bounds(space, base, imu_len, dvl_len)
    alpha = trial.suggest_int("alpha", a_low, a_high) if space.alpha else base.alpha
    beta = trial.suggest_int("beta", space.beta[0], min(space.beta[1], alpha)) if space.beta else base.beta
    D = trial.suggest_categorical("D", list(space.D)) if space.D else base.D
    h = trial.suggest_categorical(_h_name(space, D), [h for h in space.h if D % h == 0]) if space.h else base.h
    ffe = trial.suggest_categorical("ffe", list(space.ffe)) if space.ffe else base.ffe
    b = trial.suggest_int("b", *space.b) if space.b else base.b
    k = trial.suggest_int("k", *space.k) if space.k else base.k
    lr = trial.suggest_float("lr", *space.lr, log=True) if space.lr else base_lr
    model = replace(base, alpha=alpha, beta=beta, D=D, h=h, ffe=ffe, b=b, k=k)
    check_config(model, imu_len, dvl_len)
    return model, lr


def _view_distributions(space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int) -> dict:
    """Return one fixed distribution per searched key (the study's own ranges depend on earlier draws)."""
    from optuna.distributions import CategoricalDistribution, FloatDistribution, IntDistribution

    out = {}
    for key in KEYS:
        v = getattr(space, key)
        if v is None:
            continue
        if key == "lr":
            out[key] = FloatDistribution(v[0], v[1], log=True)
        elif key == "alpha":
            out[key] = IntDistribution(*alpha_bounds(space, base, imu_len, dvl_len))
        elif key in RANGES:
            out[key] = IntDistribution(v[0], v[1])
        else:
            out[key] = CategoricalDistribution(list(v))
    return out


# --- the study and its storage ---------------------------------------------------------------------

@contextlib.contextmanager
def _quiet():
    """Silence Optuna's notes on the experimental heartbeat API and on asking without Study.optimize."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", optuna.exceptions.ExperimentalWarning)
        warnings.filterwarnings("ignore", message="Heartbeat of storage is supposed to be used")
        yield


def _redact(url: str) -> str:
    return re.sub(r"//[^/@]*@", "//***@", url)


@dataclass(frozen=True)
class Storage:
    optuna: object          # the Optuna storage
    url: str                # what tune.storage resolved to, password hidden
    lock: Path              # the file that serialises claims of the processes on this machine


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
        path = Path(url[len("sqlite:///"):])
    if path is not None and not path.parent.is_dir():
        raise ConfigError(f"tune.storage: folder {path.parent} does not exist")
    lock = Path(f"{path}.claim") if path is not None else default.parent / "study.claim"
    try:
        with _quiet():
            if path is not None and path.suffix == ".log":
                return Storage(JournalStorage(JournalFileBackend(str(path))), f"journal file {path}", lock)
            timeout = {"timeout": 60} if url.startswith("sqlite") else {"connect_timeout": 5}
            storage = RDBStorage(url, engine_kwargs={"connect_args": timeout}, heartbeat_interval=heartbeat_s,
                                 grace_period=2 * heartbeat_s,
                                 heartbeat_stale_trial_callback=RetryHeartbeatStaleTrialCallback())
    except Exception as err:  # noqa: BLE001 - a missing driver, a refused connection, a bad URL: all unreachable
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise ConfigError(f"tune.storage: cannot open {_redact(url)} ({reason})") from None
    return Storage(storage, _redact(url), lock)


def ensure_default_study_file(path: Path) -> None:
    """Create an empty Optuna SQLite file at `path` when missing (the DVC out exists for any storage)."""
    if not Path(path).exists():
        optuna.storages.RDBStorage(f"sqlite:///{Path(path).resolve()}")


def _fingerprint(samples: dict) -> str:
    digest = hashlib.sha256()
    for name in ("imu", "dvl_past", "target"):
        digest.update(np.ascontiguousarray(samples[name]).tobytes())
    return digest.hexdigest()


def study_name(tune: TuneConfig, objective: Objective) -> str:
    """Return `<tune.study_name>-<fold>-<hash>`: the hash of all that decides a trial's result."""
    t = objective.train_cfg
    fixed = {k: v for k, v in asdict(objective.model).items() if getattr(tune.space, k, None) is None}
    decides = {"fold": tune.fold, "space": asdict(tune.space), "max_epochs": tune.max_epochs,
               "prune": [tune.prune_startup_trials, tune.prune_warmup_epochs], "model": fixed,
               "train": [None if tune.space.lr else t.lr, t.batch_size, t.patience, t.target, OPTIMIZER],
               "seed": objective.seed,
               "data": [_fingerprint(objective.train), _fingerprint(objective.val)], "stats": objective.stats}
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
    pruner = optuna.pruners.MedianPruner(n_startup_trials=tune.prune_startup_trials,
                                         n_warmup_steps=tune.prune_warmup_epochs)
    with claim_lock(storage.lock):
        return optuna.create_study(storage=storage.optuna, study_name=name, direction="minimize",
                                   pruner=pruner, load_if_exists=True)


def _sampler(seed: int, number: int, tune: TuneConfig) -> optuna.samplers.BaseSampler:
    # Seeded per trial number, so a trial's draw depends on the seed, its number and the trials before
    # it, whichever process runs it and however often the study was restarted.
    trial_seed = int(np.random.SeedSequence([seed, number]).generate_state(1)[0])
    with _quiet():
        return optuna.samplers.TPESampler(seed=trial_seed, n_startup_trials=tune.tpe_startup_trials,
                                          constant_liar=True)


# --- claiming trials among several processes ---------------------------------------------------------

def _start_time(pid: int) -> str | None:
    """Return the start time of process `pid` from /proc ('' without /proc), None if it is gone."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except FileNotFoundError:
        if Path("/proc/self").exists():
            return None
        try:
            os.kill(pid, 0)
            return ""
        except ProcessLookupError:
            return None
        except PermissionError:
            return ""
    fields = stat.rsplit(")", 1)[1].split()
    return None if fields[0] == "Z" else fields[19]


def worker_id() -> str:
    """Return host:pid:start of this process (the start time tells a reused pid apart)."""
    return f"{socket.gethostname()}:{os.getpid()}:{_start_time(os.getpid())}"


def _dead(worker: str) -> bool:
    """Return True when `worker` ran on this machine and its process has ended."""
    host, pid, start = worker.rsplit(":", 2)
    return host == socket.gethostname() and _start_time(int(pid)) != start


def _retried(trials) -> set[int]:
    return {n for t in trials for n in t.system_attrs.get("retry_history", [])}


def places(trials) -> list:
    """Return the trials that hold one of the study's n_trials places: all but retried and surplus ones."""
    gone = _retried(trials)
    return [t for t in trials if t.number not in gone and not t.user_attrs.get(SURPLUS)]


def finished(study: optuna.Study) -> int:
    """Return the number of finished trials that count toward n_trials."""
    return sum(t.state.is_finished() for t in places(study.get_trials(deepcopy=False)))


def _fail_and_retry(study: optuna.Study, trial) -> None:
    import copy

    from optuna.storages import RetryHeartbeatStaleTrialCallback

    study.tell(trial.number, state=TrialState.FAIL, skip_if_finished=True)
    with _quiet():
        # A copy: the callback extends the retry history list it is given.
        RetryHeartbeatStaleTrialCallback()(study, copy.deepcopy(trial))


def release_dead(study: optuna.Study) -> list[int]:
    """Fail the running trials whose process has died and queue their retries; return their numbers."""
    with _quiet():
        optuna.storages.fail_stale_trials(study)   # SQL heartbeat: processes on other machines
    released = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        worker = t.user_attrs.get(WORKER)
        age_s = (datetime.now() - t.datetime_start).total_seconds() if t.datetime_start else 0.0
        if (_dead(worker) if worker else age_s > CLAIM_GRACE_S):
            _fail_and_retry(study, t)
            released.append(t.number)
    return released


def claim(study: optuna.Study, n_trials: int, seed: int, tune: TuneConfig):
    """Return the next trial to run here (a queued retry first), or None when all places are taken."""
    taken = places(study.get_trials(deepcopy=False))
    if len(taken) >= n_trials and not any(t.state == TrialState.WAITING for t in taken):
        return None
    with _quiet():
        trial = study.ask()
    # The lock only serialises this machine: a process elsewhere may have taken the last place since.
    ahead = [t for t in places(study.get_trials(deepcopy=False)) if t.number < trial.number]
    if len(ahead) >= n_trials:
        trial.set_user_attr(SURPLUS, True)
        study.tell(trial, state=TrialState.FAIL)
        return None
    trial.set_user_attr(WORKER, worker_id())
    study.sampler = _sampler(seed, trial.number, tune)
    return trial


@contextlib.contextmanager
def _heartbeat(storage, trial_id: int, interval_s: int):
    """Record the trial's heartbeat every interval_s seconds during the block (SQL storages only)."""
    if not isinstance(storage, optuna.storages.RDBStorage):
        yield
        return
    stop = threading.Event()

    def beat():
        while True:
            storage.record_heartbeat(trial_id)
            if stop.wait(interval_s):
                return

    thread = threading.Thread(target=beat, daemon=True)
    thread.start()
    try:
        yield
    finally:
        stop.set()
        thread.join()


# --- MLflow ------------------------------------------------------------------------------------------

STUDY_TAG = "stbeamsnet.study"


@dataclass(frozen=True)
class StudyTracking:
    client: object
    experiment_id: str
    parent_id: str


def open_tracking(uri: str | None, experiment: str, study: optuna.Study, params: dict, lock: Path) -> StudyTracking:
    """Return the study's MLflow parent run (one per study, found again by its name) and a client."""
    from mlflow.entities import Param

    with claim_lock(lock):   # the first process to open an MLflow store creates its tables
        client = tracking.client(uri)
        exp_id = tracking.experiment_id(client, experiment)
        found = client.search_runs([exp_id], filter_string=f"tags.`{STUDY_TAG}` = '{study.study_name}'",
                                   order_by=["attributes.start_time ASC"], max_results=1)
        if found:
            parent = found[0].info.run_id
            client.update_run(parent, status="RUNNING")
        else:
            parent = client.create_run(exp_id, run_name=f"tune {study.study_name}",
                                       tags={tracking.ROLE: "study", STUDY_TAG: study.study_name}).info.run_id
            flat = [Param(k, v[:6000]) for k, v in tracking.flatten(params).items()]
            for i in range(0, len(flat), 100):   # MLflow takes at most 100 params per batch
                client.log_batch(parent, params=flat[i:i + 100])
    return StudyTracking(client, exp_id, parent)


def _start_trial_run(track: StudyTracking, number: int, params: dict) -> str:
    return tracking.child_run(track.client, track.experiment_id, track.parent_id, f"trial {number}",
                              {**params, "trial": number}, tags={tracking.ROLE: "trial", "state": "running"})


def _end_trial_run(track: StudyTracking, run_id: str, state: TrialState, losses: dict[int, float],
                   value: float | None) -> None:
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [Metric("val_loss", v, now, epoch) for epoch, v in sorted(losses.items())]
    if value is not None:
        metrics.append(Metric("value", value, now, 0))
    if metrics:
        track.client.log_batch(run_id, metrics=metrics)
    track.client.set_tag(run_id, "state", _state_tag(state))
    track.client.set_terminated(run_id, "FAILED" if state == TrialState.FAIL else "FINISHED")


def _state_tag(state: TrialState) -> str:
    return {TrialState.COMPLETE: "complete", TrialState.PRUNED: "pruned"}.get(state, "failed")


def sync_tracking(study: optuna.Study, track: StudyTracking) -> None:
    """Close the MLflow runs of trials that ended without their process (killed, then failed here)."""
    for t in study.get_trials(deepcopy=False):
        run_id = t.user_attrs.get(RUN)
        if not run_id or not t.state.is_finished() or t.user_attrs.get(SURPLUS):
            continue
        run = track.client.get_run(run_id)
        if run.info.status == "RUNNING":
            # A retry inherits the user attrs of its failed trial, so only close runs of this trial.
            if run.data.tags.get("mlflow.runName") == f"trial {t.number}":
                track.client.set_tag(run_id, "state", _state_tag(t.state))
                track.client.set_terminated(run_id, "FAILED" if t.state == TrialState.FAIL else "FINISHED")


# --- running trials ----------------------------------------------------------------------------------

class ValLoss(L.Callback):
    """Records the validation loss of every epoch, before a pruning callback may stop the trial."""

    def __init__(self):
        self.losses: dict[int, float] = {}

    def on_validation_end(self, trainer, pl_module):
        if not trainer.sanity_checking and "val_loss" in trainer.callback_metrics:
            self.losses[pl_module.current_epoch] = float(trainer.callback_metrics["val_loss"])


def run_trial(study: optuna.Study, trial, objective: Objective, tune: TuneConfig, storage: Storage,
              track: StudyTracking | None) -> TrialState:
    """Train one trial, tell the study its best validation loss (or pruned / failed); return its state."""
    imu_len, dvl_len = objective.lengths
    model, lr = suggest(trial, tune.space, objective.model, objective.train_cfg.lr, imu_len, dvl_len)
    params = {**{k: getattr(model, k) for k in KEYS if k != "lr"}, "lr": lr}
    trial.set_user_attr(PARAMS, params)
    if track is not None:
        trial.set_user_attr(RUN, _start_trial_run(track, trial.number, params))
    history = ValLoss()
    state, value, error = TrialState.FAIL, None, None
    # The trial's id is what the SQL heartbeat is recorded under.
    with _heartbeat(storage.optuna, trial._trial_id, tune.heartbeat_s):
        try:
            fit(objective.train, objective.val, objective.stats, model, replace(objective.train_cfg, lr=lr),
                objective.seed, ckpt_dir=None, max_epochs=tune.max_epochs, progress=False,
                callbacks=[history, PyTorchLightningPruningCallback(trial, monitor="val_loss")])
            finite = [v for v in history.losses.values() if math.isfinite(v)]
            if finite:
                state, value = TrialState.COMPLETE, min(finite)
        except optuna.TrialPruned:
            state = TrialState.PRUNED
        except (KeyboardInterrupt, SystemExit) as err:   # Lightning turns Ctrl-C into SystemExit
            error = err
        except Exception as err:  # noqa: BLE001 - recorded as failed, then raised
            error = err
    if isinstance(error, (KeyboardInterrupt, SystemExit)):
        _fail_and_retry(study, study.get_trials(deepcopy=False)[trial.number])
    else:
        study.tell(trial, value, state=state)
    if track is not None:
        _end_trial_run(track, trial.user_attrs[RUN], state, history.losses, value)
    if error is not None:
        raise error
    return state


def run_trials(study: optuna.Study, storage: Storage, objective: Objective, tune: TuneConfig,
               track: StudyTracking | None, wait: bool = True, poll_s: float = 1.0) -> int:
    """Run trials here until the study holds tune.n_trials finished ones; return how many ran here.

    With `wait`, trials that other processes are running are waited for (and failed and retried if
    their process dies); without it, the process returns as soon as no place is left to claim.
    """
    imu_len, dvl_len = objective.lengths
    check_settings(tune)
    check_space(tune.space, objective.model, imu_len, dvl_len)
    ran = 0
    while True:
        with claim_lock(storage.lock):
            for number in release_dead(study):
                print(f"tune: trial {number} was running in a process that died; failed, queued again", flush=True)
            trial = claim(study, tune.n_trials, objective.seed, tune)
        if trial is None:
            if not wait or finished(study) >= tune.n_trials:
                return ran
            time.sleep(poll_s)
            continue
        start = time.monotonic()
        state = run_trial(study, trial, objective, tune, storage, track)
        ran += 1
        done = study.get_trials(deepcopy=False)[trial.number]
        value = f"{done.value:.5f}" if done.value is not None else "-"
        print(f"tune: trial {trial.number} {state.name.lower()} value {value} ({time.monotonic() - start:.1f} s, "
              f"{finished(study)}/{tune.n_trials} finished)", flush=True)


# --- results -------------------------------------------------------------------------------------------

def trial_counts(study: optuna.Study) -> dict[str, int]:
    """Return how many trials ran, completed, were pruned, failed, were retried or were surplus."""
    trials = study.get_trials(deepcopy=False)
    surplus = sum(bool(t.user_attrs.get(SURPLUS)) for t in trials)
    count = {s: sum(t.state == s for t in trials) for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)}
    failed = count[TrialState.FAIL] - surplus
    return {"run": count[TrialState.COMPLETE] + count[TrialState.PRUNED] + failed,
            "complete": count[TrialState.COMPLETE], "pruned": count[TrialState.PRUNED], "failed": failed,
            "retried": len(_retried(trials)), "surplus": surplus,
            "running": sum(t.state == TrialState.RUNNING for t in trials),
            "waiting": sum(t.state == TrialState.WAITING for t in trials)}


def trials_table(study: optuna.Study) -> pd.DataFrame:
    """Return one row per trial: number, state, value, duration, epochs reported, the parameters, a note."""
    trials = study.get_trials(deepcopy=False)
    retried_as = {n: t.number for t in trials for n in t.system_attrs.get("retry_history", [])[-1:]}
    rows = []
    for t in trials:
        note = ""
        if t.user_attrs.get(SURPLUS):
            note = "not run: n_trials were already claimed"
        elif t.number in retried_as:
            note = f"its process died; retried as trial {retried_as[t.number]}"
        elif "failed_trial" in t.system_attrs:
            note = f"retry of trial {t.system_attrs['failed_trial']}"
        params = t.user_attrs.get(PARAMS, {}) if not t.user_attrs.get(SURPLUS) else {}
        duration = t.duration.total_seconds() if t.duration is not None else None
        rows.append({"number": t.number, "state": t.state.name, "value": t.value, "duration_s": duration,
                     "epochs": len(t.intermediate_values), **{k: params.get(k) for k in KEYS}, "note": note})
    return pd.DataFrame(rows, columns=["number", "state", "value", "duration_s", "epochs", *KEYS, "note"])


def best_config(study: optuna.Study, base: ModelConfig) -> tuple[int, float, ModelConfig, float]:
    """Return the best complete trial's number, validation loss, model and learning rate."""
    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        raise ValueError(f"tune: study {study.study_name} has no complete trial; raise tune.n_trials or "
                         "tune.prune_startup_trials")
    best = study.best_trial
    params = best.user_attrs[PARAMS]
    return best.number, best.value, replace(base, **{k: params[k] for k in KEYS if k != "lr"}), params["lr"]


def score_tuned(objective: Objective, model: ModelConfig, lr: float, test: dict, model_dir: Path) -> dict:
    """Return {method: metrics} on the test outages of `model` trained on the fold with train.* settings."""
    # fit keeps model_dir only when its checkpoints are of this very run, so an interrupted final
    # training resumes and an earlier best configuration is never continued.
    module = fit(objective.train, objective.val, objective.stats, model, replace(objective.train_cfg, lr=lr),
                 objective.seed, ckpt_dir=model_dir, progress=False)
    return table_metrics(predictions_table(test, method_forecasts(module, test)))


def check_inputs(paths: TuningPaths, fold: str) -> None:
    """Raise FileNotFoundError when the train stage's metrics of the fold are missing."""
    if not paths.fold_metrics.exists():
        raise FileNotFoundError(f"{paths.fold_metrics}: missing; run the train stage of fold {fold} first "
                                f"(dvc repro train@{fold})")


def heldout(tuned: dict, fold_metrics_path: Path) -> dict:
    """Return the tuned model's, the configured model's and MA's test metrics side by side."""
    configured = read_json(fold_metrics_path)
    ours, theirs = tuned["ma"]["rmse"], configured["ma"]["rmse"]
    if not math.isclose(ours, theirs, rel_tol=1e-4, abs_tol=1e-6):
        raise ValueError(f"{fold_metrics_path}: MA rmse {theirs:.6f} differs from {ours:.6f} on this data; "
                         "rerun the train stage for this fold")
    return {"tuned": tuned[MODEL], "configured": configured[MODEL], "ma": configured["ma"]}


def history_figure(study: optuna.Study, path: Path) -> Path:
    """Write the validation loss of every trial and the best so far, by trial number."""
    from stbeamsnet.plots import save   # first: it selects the Agg backend

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 3.4))
    trials = study.get_trials(deepcopy=False)
    for state, style in ((TrialState.COMPLETE, "o"), (TrialState.PRUNED, "x")):
        shown = [t for t in trials if t.state == state and t.value is not None]
        label = "complete" if state == TrialState.COMPLETE else "pruned (last epoch's loss)"
        ax.plot([t.number for t in shown], [t.value for t in shown], style, label=label)
    complete = sorted((t.number, t.value) for t in trials if t.state == TrialState.COMPLETE)
    if complete:
        ax.step([n for n, _ in complete], np.minimum.accumulate([v for _, v in complete]), "k-", where="post",
                lw=1, label="best so far")
        ax.set_yscale("log" if min(v for _, v in complete) > 0 else "linear")
    else:
        ax.text(0.5, 0.5, "no complete trial yet", ha="center", va="center", transform=ax.transAxes)
    ax.set_xlabel("trial")
    ax.set_ylabel("validation loss")
    ax.set_title(f"Tuning history ({study.study_name})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)


def importances(study: optuna.Study, space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int,
                seed: int) -> dict[str, float]:
    """Return the fANOVA importance of each searched key over the complete trials (needs two or more)."""
    distributions = _view_distributions(space, base, imu_len, dvl_len)
    # Rebuilt on fixed distributions: the study's own depend on earlier draws (beta on alpha, h on D).
    view = optuna.create_study(direction="minimize")
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        params = {k: t.user_attrs[PARAMS][k] for k in distributions}
        view.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, value=t.value))
    if len(view.trials) < 2:
        raise ValueError(f"parameter importance needs at least 2 complete trials, the study has {len(view.trials)}")
    evaluator = optuna.importance.FanovaImportanceEvaluator(seed=seed)
    return optuna.importance.get_param_importances(view, evaluator=evaluator)


def importance_figure(values: dict[str, float] | str, n_complete: int, path: Path) -> Path:
    """Write a bar chart of the importances, or the reason there are none."""
    from stbeamsnet.plots import save   # first: it selects the Agg backend

    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.2))
    if isinstance(values, str):
        ax.text(0.5, 0.5, values, ha="center", va="center", wrap=True, transform=ax.transAxes)
        ax.set_axis_off()
    else:
        names = list(values)[::-1]
        ax.barh(names, [values[n] for n in names])
        ax.set_xlabel("importance (fANOVA, complete trials)")
    ax.set_title(f"Hyper-parameter importance ({n_complete} complete trials)", fontsize=9)
    fig.tight_layout()
    return save(fig, path)


def write_best_params(path: Path, study: optuna.Study, number: int, value: float, model: ModelConfig,
                      lr: float, fold: str) -> None:
    """Write best_params.yaml: the model and learning rate of the best trial, as Hydra overrides too."""
    block = {"model": asdict(model), "train": {"lr": lr}}
    overrides = " ".join([f"model.{k}={v}" for k, v in asdict(model).items()] + [f"train.lr={lr:.6g}"])
    with atomic_file(path) as f:
        f.write(f"# Best trial {number} of study {study.study_name}: validation loss {value:.6g} on fold {fold}.\n"
                "# Not applied to conf/; to train with it: python -m pipeline.train <overrides below>\n")
        yaml.safe_dump({**block, "overrides": overrides, "trial": number, "value": float(value),
                        "study": study.study_name}, f, sort_keys=False, width=1000)


def finish(study: optuna.Study, objective: Objective, test: dict, tune: TuneConfig, paths: TuningPaths,
           storage: Storage, track: StudyTracking | None, started: float) -> dict:
    """Train and score the best configuration, write every output of the stage; return the summary."""
    number, value, model, lr = best_config(study, objective.model)
    tuned = score_tuned(objective, model, lr, test, paths.model_dir)
    compared = heldout(tuned, paths.fold_metrics)
    table = trials_table(study)
    with atomic_file(paths.trials) as f:
        table.to_csv(f, index=False)
    write_best_params(paths.best_params, study, number, value, model, lr, tune.fold)
    history_figure(study, paths.history_figure)
    imu_len, dvl_len = objective.lengths
    try:
        importance = importances(study, tune.space, objective.model, imu_len, dvl_len, objective.seed)
    except Exception as err:  # noqa: BLE001 - too few trials or nothing to explain: a figure says so
        importance = f"no importance: {err}"
    n_complete = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    importance_figure(importance, n_complete, paths.importance_figure)
    summary = {"study": study.study_name, "storage": storage.url, "fold": tune.fold, "n_trials": tune.n_trials,
               "trials": trial_counts(study),
               "best": {"trial": number, "val_loss": value, "params": {**asdict(model), "lr": lr}},
               "importance": importance,
               "heldout": compared,
               "seconds": {"stage": time.monotonic() - started,
                           "trials_total": float(table["duration_s"].fillna(0).sum())}}
    write_json(paths.summary, summary)
    if track is not None:
        sync_tracking(study, track)
        tracking.log_metrics(track.client, track.parent_id, {"best_val_loss": value, "heldout": compared})
        for p in (paths.summary, paths.best_params, paths.trials, paths.history_figure, paths.importance_figure):
            track.client.log_artifact(track.parent_id, str(p))
        track.client.set_terminated(track.parent_id)
    return summary
