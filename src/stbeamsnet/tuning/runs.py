"""The study's MLflow runs: one parent per study, a child per trial.

The parent run's id is kept in the study (a user attr), so every process on the study, on any machine,
logs under the same parent. The process that created the study creates the parent; the others wait for
its id (MLflow has no way to create a run only if none exists).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import optuna
from optuna.trial import TrialState

from stbeamsnet import tracking

STUDY_TAG = "stbeamsnet.study"
PARENT = "mlflow_parent"  # the study's user attr: its MLflow parent run
PARAMS, RUN, PROCESS = "params", "mlflow_run", "process"  # trial user attrs; PROCESS is host:pid


def retried(trials) -> set[int]:
    """Return the numbers of the trials that a retry replaced."""
    return {n for t in trials for n in t.system_attrs.get("retry_history", [])}


@dataclass(frozen=True)
class StudyTracking:
    client: object
    experiment_id: str
    parent_id: str


def open_tracking(
    uri: str | None, experiment: str, study: optuna.Study, params: dict, created: bool, wait_s: float = 60.0
) -> StudyTracking:
    """Return the study's MLflow parent run and a client; the parent is created by the study's creator."""
    client = tracking.client(uri)
    exp_id = tracking.experiment_id(client, experiment)
    parent = study.user_attrs.get(PARENT)
    deadline = time.monotonic() + (0 if created or study.trials else wait_s)
    while parent is None and time.monotonic() < deadline:  # the creator is making it right now
        time.sleep(0.2)
        parent = study.user_attrs.get(PARENT)
    if parent is None:  # this process created the study (or its creator died before making the parent)
        parent = client.create_run(
            exp_id, run_name=f"tune {study.study_name}", tags={tracking.ROLE: "study", STUDY_TAG: study.study_name}
        ).info.run_id
        tracking.log_params(client, parent, params)
        study.set_user_attr(PARENT, parent)
    else:
        client.update_run(parent, status="RUNNING")
    return StudyTracking(client, exp_id, parent)


def start_trial_run(track: StudyTracking, number: int, params: dict) -> str:
    return tracking.child_run(
        track.client,
        track.experiment_id,
        track.parent_id,
        f"trial {number}",
        {**params, "trial": number},
        tags={tracking.ROLE: "trial", "state": "running"},
    )


def end_trial_run(
    track: StudyTracking, run_id: str, state: TrialState, losses: dict[int, float], value: float | None
) -> None:
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [Metric("val_loss", v, now, epoch) for epoch, v in sorted(losses.items())]
    if value is not None:
        metrics.append(Metric("value", value, now, 0))
    if metrics:
        track.client.log_batch(run_id, metrics=metrics)
    track.client.set_tag(run_id, "state", state_tag(state))
    track.client.set_terminated(run_id, "FAILED" if state == TrialState.FAIL else "FINISHED")


def state_tag(state: TrialState) -> str:
    return {TrialState.COMPLETE: "complete", TrialState.PRUNED: "pruned"}.get(state, "failed")
