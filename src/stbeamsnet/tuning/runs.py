"""The study's MLflow runs: one parent per study (found again by its name), a child per trial."""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import optuna
from optuna.trial import TrialState

from stbeamsnet import tracking
from stbeamsnet.tuning.storage import claim_lock

STUDY_TAG = "stbeamsnet.study"


@dataclass(frozen=True)
class StudyTracking:
    client: object
    experiment_id: str
    parent_id: str


def open_tracking(uri: str | None, experiment: str, study: optuna.Study, params: dict, lock: Path) -> StudyTracking:
    """Return the study's MLflow parent run (one per study, found again by its name) and a client."""
    with claim_lock(lock):  # the first process to open an MLflow store creates its tables
        client = tracking.client(uri)
        exp_id = tracking.experiment_id(client, experiment)
        found = client.search_runs(
            [exp_id],
            filter_string=f"tags.`{STUDY_TAG}` = '{study.study_name}'",
            order_by=["attributes.start_time ASC"],
            max_results=1,
        )
        if found:
            parent = found[0].info.run_id
            client.update_run(parent, status="RUNNING")
        else:
            parent = client.create_run(
                exp_id, run_name=f"tune {study.study_name}", tags={tracking.ROLE: "study", STUDY_TAG: study.study_name}
            ).info.run_id
            tracking.log_params(client, parent, params)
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
