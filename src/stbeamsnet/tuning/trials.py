"""Running the study's trials, from one process or many, on one machine or several.

Optuna does the bookkeeping. `Study.optimize` asks the storage for each trial, a queued retry first;
the storage's heartbeat fails a trial whose process died, and `RetryHeartbeatStaleTrialCallback`
queues it again with its parameters; `MaxTrialsCallback` stops every process once tune.n_trials
places are taken (by complete, pruned, running or queued trials; a failed one gives its place to its
retry). Two things here are the project's own, because Optuna lacks them: a sampler seeded per trial
number (Optuna seeds one per process, so a draw would depend on which process asked for it), and the
main process's wait for the trials that other processes are still running, so that it writes the
stage's outputs only once the study is whole. And a process whose trial another process failed (its
heartbeat came late: a stalled or overloaded machine) leaves that trial to its retry and goes on,
where Optuna's `Study.optimize` would stop with "Cannot tell a FAIL trial".
"""

from __future__ import annotations

import logging
import math
import os
import socket
import time
from dataclasses import replace

import lightning as L
import numpy as np
import optuna
from optuna.exceptions import UpdateFinishedTrialError
from optuna.storages import RetryHeartbeatStaleTrialCallback, fail_stale_trials
from optuna.study import MaxTrialsCallback
from optuna.trial import TrialState
from optuna_integration import PyTorchLightningPruningCallback

from stbeamsnet.model.training import fit
from stbeamsnet.tuning.runs import PARAMS, PROCESS, RUN, StudyTracking, end_trial_run, retried, start_trial_run
from stbeamsnet.tuning.settings import Objective, TuneConfig, check_settings
from stbeamsnet.tuning.space import KEYS, check_space, suggest
from stbeamsnet.tuning.storage import quiet

COUNTED = (TrialState.COMPLETE, TrialState.PRUNED)  # the trials that tune.n_trials counts
PLACES = (*COUNTED, TrialState.RUNNING, TrialState.WAITING)  # those that hold one of its places


def sampler(seed: int, number: int, tune: TuneConfig) -> optuna.samplers.BaseSampler:
    # Seeded per trial number, so a trial's draw depends on the seed, its number and the trials before
    # it, whichever process runs it and however often the study was restarted.
    trial_seed = int(np.random.SeedSequence([seed, number]).generate_state(1)[0])
    with quiet():
        return optuna.samplers.TPESampler(seed=trial_seed, n_startup_trials=tune.tpe_startup_trials, constant_liar=True)


def counted(study: optuna.Study) -> int:
    """Return the number of trials that count toward tune.n_trials: the complete and pruned ones."""
    return len(study.get_trials(deepcopy=False, states=COUNTED))


class TakenOver(Exception):
    """Another process failed this process's trial, finding its heartbeat late, and queued its retry."""


class NoTakenOverTraceback(logging.Filter):
    """Keeps Optuna's line on a taken-over trial, without the traceback: nothing failed in this process."""

    def filter(self, record: logging.LogRecord) -> bool:
        if record.exc_info and isinstance(record.exc_info[1], TakenOver):
            record.exc_info, record.exc_text = None, None
        return True


logging.getLogger("optuna.study._optimize").addFilter(NoTakenOverTraceback())


class ValLoss(L.Callback):
    """Records the validation loss of every epoch, before a pruning callback may stop the trial."""

    def __init__(self):
        self.losses: dict[int, float] = {}

    def on_validation_end(self, trainer, pl_module):
        if not trainer.sanity_checking and "val_loss" in trainer.callback_metrics:
            self.losses[pl_module.current_epoch] = float(trainer.callback_metrics["val_loss"])


def trial_objective(objective: Objective, tune: TuneConfig, track: StudyTracking | None, mine: list[int]):
    """Return the function Study.optimize calls: train one trial, return its best validation loss.

    The id of every trial it starts is appended to `mine`.
    """
    imu_len, dvl_len = objective.lengths

    def run(trial: optuna.Trial) -> float:
        mine.append(trial._trial_id)
        trial.study.sampler = sampler(objective.seed, trial.number, tune)  # before the first draw
        model, lr = suggest(trial, tune.space, objective.model, objective.train_cfg.lr, imu_len, dvl_len)
        params = {**{k: getattr(model, k) for k in KEYS if k != "lr"}, "lr": lr}
        trial.set_user_attr(PARAMS, params)
        trial.set_user_attr(PROCESS, f"{socket.gethostname()}:{os.getpid()}")
        run_id = start_trial_run(track, trial.number, params) if track is not None else None
        if run_id is not None:
            trial.set_user_attr(RUN, run_id)
        history, state, value = ValLoss(), TrialState.FAIL, None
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
            if not finite:  # it diverged: it fills its place, but no configuration is chosen from it
                raise optuna.TrialPruned("no finite validation loss")
            state, value = TrialState.COMPLETE, min(finite)
            return value
        except UpdateFinishedTrialError as err:  # a report or an attr: stop training, the retry runs it
            raise TakenOver("another process failed it, finding its heartbeat late") from err
        except optuna.TrialPruned:
            state = TrialState.PRUNED
            raise
        except (KeyboardInterrupt, SystemExit) as err:  # Lightning turns Ctrl-C into SystemExit
            # Queued again with its parameters, as a dead process's trial is; Optuna then fails this one.
            with quiet():
                RetryHeartbeatStaleTrialCallback()(trial.study, trial.study._storage.get_trial(trial._trial_id))
            raise KeyboardInterrupt from err
        finally:
            if run_id is not None:
                end_trial_run(track, run_id, state, history.losses, value)

    return run


def taken_over(study: optuna.Study, trial_id: int) -> int | None:
    """Return the trial's number if another process failed it as stale and queued its retry, else None."""
    trial = study._storage.get_trial(trial_id)
    if trial.state == TrialState.FAIL and trial.number in retried(study.get_trials(deepcopy=False)):
        return trial.number
    return None


def report(study: optuna.Study, trial: optuna.trial.FrozenTrial, n_trials: int) -> None:
    value = f"{trial.value:.5f}" if trial.value is not None else "-"
    duration = trial.duration.total_seconds() if trial.duration else 0.0
    print(
        f"tune: trial {trial.number} {trial.state.name.lower()} value {value} ({duration:.1f} s, "
        f"{counted(study)}/{n_trials} counted)",
        flush=True,
    )


def run_trials(
    study: optuna.Study,
    objective: Objective,
    tune: TuneConfig,
    track: StudyTracking | None,
    wait: bool = True,
    poll_s: float = 1.0,
) -> int:
    """Run trials here until the study holds tune.n_trials complete or pruned ones; return how many ran here.

    With `wait`, the trials that other processes are running are waited for, and retried here if
    their heartbeat stops; without it, the process returns once every place is taken.
    """
    check_settings(tune)
    check_space(tune.space, objective.model, *objective.lengths)
    mine: list[int] = []
    run = trial_objective(objective, tune, track, mine)
    ran = 0

    def note(study: optuna.Study, trial: optuna.trial.FrozenTrial) -> None:
        nonlocal ran
        ran += 1
        report(study, trial, tune.n_trials)

    # Running and queued trials hold their places too: a killed trial's place waits for its retry.
    stop = MaxTrialsCallback(tune.n_trials, states=PLACES)
    while True:
        with quiet():
            fail_stale_trials(study)  # a silent heartbeat: failed, and its retry queued
        queued = len(study.get_trials(deepcopy=False, states=(TrialState.WAITING,)))
        left = max(tune.n_trials - len(study.get_trials(deepcopy=False, states=PLACES)), 0)
        # The queued retries first, even when every place is taken: a retry queued while another process
        # took the last place would otherwise wait forever. The callback stops here when the places are taken.
        if left + queued > 0:
            try:
                study.optimize(run, n_trials=left + queued, callbacks=[note, stop])
            # Optuna refuses to tell a trial that another process failed: ValueError, or an
            # AssertionError when the trial itself returned (a TakenOver stays inside Optuna).
            except (ValueError, AssertionError):
                number = taken_over(study, mine[-1]) if mine else None
                if number is None:
                    raise
                run_id = study._storage.get_trial(mine[-1]).user_attrs.get(RUN)
                if track is not None and run_id:  # it may have ended its MLflow run as complete
                    end_trial_run(track, run_id, TrialState.FAIL, {}, None)
                print(
                    f"tune: trial {number} was failed by another process, which found its heartbeat "
                    f"over {2 * tune.heartbeat_s} s late; its retry takes its place",
                    flush=True,
                )
            continue
        if not wait or not study.get_trials(deepcopy=False, states=(TrialState.RUNNING,)):
            return ran
        time.sleep(poll_s)
