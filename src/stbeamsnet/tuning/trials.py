"""Running the study's trials, from one or several processes on one study.

Trials are claimed one at a time, so several processes on one study run exactly n_trials between
them; a trial whose process died is failed and re-queued with the same parameters.
"""

from __future__ import annotations

import contextlib
import math
import os
import socket
import threading
import time
from dataclasses import replace
from datetime import datetime
from pathlib import Path

import lightning as L
import numpy as np
import optuna
from optuna.trial import TrialState
from optuna_integration import PyTorchLightningPruningCallback

from stbeamsnet.model.training import fit
from stbeamsnet.tuning.runs import StudyTracking, end_trial_run, start_trial_run
from stbeamsnet.tuning.settings import Objective, TuneConfig, check_settings
from stbeamsnet.tuning.space import KEYS, check_space, suggest
from stbeamsnet.tuning.storage import Storage, claim_lock, quiet

PARAMS, WORKER, RUN, SURPLUS = "params", "worker", "mlflow_run", "surplus"  # trial user attrs
CLAIM_GRACE_S = 60  # a running trial without a worker after this long was killed while claimed


def sampler(seed: int, number: int, tune: TuneConfig) -> optuna.samplers.BaseSampler:
    # Seeded per trial number, so a trial's draw depends on the seed, its number and the trials before
    # it, whichever process runs it and however often the study was restarted.
    trial_seed = int(np.random.SeedSequence([seed, number]).generate_state(1)[0])
    with quiet():
        return optuna.samplers.TPESampler(seed=trial_seed, n_startup_trials=tune.tpe_startup_trials, constant_liar=True)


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


def retried(trials) -> set[int]:
    return {n for t in trials for n in t.system_attrs.get("retry_history", [])}


def places(trials) -> list:
    """Return the trials that hold one of the study's n_trials places: all but retried and surplus ones."""
    gone = retried(trials)
    return [t for t in trials if t.number not in gone and not t.user_attrs.get(SURPLUS)]


def finished(study: optuna.Study) -> int:
    """Return the number of finished trials that count toward n_trials."""
    return sum(t.state.is_finished() for t in places(study.get_trials(deepcopy=False)))


def fail_and_retry(study: optuna.Study, trial) -> None:
    import copy

    from optuna.storages import RetryHeartbeatStaleTrialCallback

    study.tell(trial.number, state=TrialState.FAIL, skip_if_finished=True)
    with quiet():
        # A copy: the callback extends the retry history list it is given.
        RetryHeartbeatStaleTrialCallback()(study, copy.deepcopy(trial))


def release_dead(study: optuna.Study) -> list[int]:
    """Fail the running trials whose process has died and queue their retries; return their numbers."""
    with quiet():
        optuna.storages.fail_stale_trials(study)  # SQL heartbeat: processes on other machines
    released = []
    for t in study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
        worker = t.user_attrs.get(WORKER)
        age_s = (datetime.now() - t.datetime_start).total_seconds() if t.datetime_start else 0.0
        if _dead(worker) if worker else age_s > CLAIM_GRACE_S:
            fail_and_retry(study, t)
            released.append(t.number)
    return released


def claim(study: optuna.Study, n_trials: int, seed: int, tune: TuneConfig):
    """Return the next trial to run here (a queued retry first), or None when all places are taken."""
    taken = places(study.get_trials(deepcopy=False))
    if len(taken) >= n_trials and not any(t.state == TrialState.WAITING for t in taken):
        return None
    with quiet():
        trial = study.ask()
    # The lock only serialises this machine: a process elsewhere may have taken the last place since.
    ahead = [t for t in places(study.get_trials(deepcopy=False)) if t.number < trial.number]
    if len(ahead) >= n_trials:
        trial.set_user_attr(SURPLUS, True)
        study.tell(trial, state=TrialState.FAIL)
        return None
    trial.set_user_attr(WORKER, worker_id())
    study.sampler = sampler(seed, trial.number, tune)
    return trial


@contextlib.contextmanager
def heartbeat(storage, trial_id: int, interval_s: int):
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


class ValLoss(L.Callback):
    """Records the validation loss of every epoch, before a pruning callback may stop the trial."""

    def __init__(self):
        self.losses: dict[int, float] = {}

    def on_validation_end(self, trainer, pl_module):
        if not trainer.sanity_checking and "val_loss" in trainer.callback_metrics:
            self.losses[pl_module.current_epoch] = float(trainer.callback_metrics["val_loss"])


def run_trial(
    study: optuna.Study, trial, objective: Objective, tune: TuneConfig, storage: Storage, track: StudyTracking | None
) -> TrialState:
    """Train one trial, tell the study its best validation loss (or pruned / failed); return its state."""
    imu_len, dvl_len = objective.lengths
    model, lr = suggest(trial, tune.space, objective.model, objective.train_cfg.lr, imu_len, dvl_len)
    params = {**{k: getattr(model, k) for k in KEYS if k != "lr"}, "lr": lr}
    trial.set_user_attr(PARAMS, params)
    if track is not None:
        trial.set_user_attr(RUN, start_trial_run(track, trial.number, params))
    history = ValLoss()
    state, value, error = TrialState.FAIL, None, None
    # The trial's id is what the SQL heartbeat is recorded under.
    with heartbeat(storage.optuna, trial._trial_id, tune.heartbeat_s):
        try:
            fit(
                objective.train,
                objective.val,
                objective.stats,
                model,
                replace(objective.train_cfg, lr=lr),
                objective.seed,
                ckpt_dir=None,
                max_epochs=tune.max_epochs,
                progress=False,
                callbacks=[history, PyTorchLightningPruningCallback(trial, monitor="val_loss")],
                noise=objective.noise,
            )
            finite = [v for v in history.losses.values() if math.isfinite(v)]
            if finite:
                state, value = TrialState.COMPLETE, min(finite)
        except optuna.TrialPruned:
            state = TrialState.PRUNED
        except (KeyboardInterrupt, SystemExit) as err:  # Lightning turns Ctrl-C into SystemExit
            error = err
        except Exception as err:  # noqa: BLE001 - recorded as failed, then raised
            error = err
    if isinstance(error, (KeyboardInterrupt, SystemExit)):
        fail_and_retry(study, study.get_trials(deepcopy=False)[trial.number])
    else:
        study.tell(trial, value, state=state)
    if track is not None:
        end_trial_run(track, trial.user_attrs[RUN], state, history.losses, value)
    if error is not None:
        raise error
    return state


def run_trials(
    study: optuna.Study,
    storage: Storage,
    objective: Objective,
    tune: TuneConfig,
    track: StudyTracking | None,
    wait: bool = True,
    poll_s: float = 1.0,
) -> int:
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
        print(
            f"tune: trial {trial.number} {state.name.lower()} value {value} ({time.monotonic() - start:.1f} s, "
            f"{finished(study)}/{tune.n_trials} finished)",
            flush=True,
        )
