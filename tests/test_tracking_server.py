"""The team's set-up on one machine: `make server` (MLflow on PostgreSQL), two tiny folds and a two-process
study on PostgreSQL logging to it over HTTP, everything read back through the REST client."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import optuna
import pytest
from mlflow.tracking import MlflowClient

from servers import wait_until_up
from stbeamsnet import tracking
from tiny_project import ROOT, finish, free_port, stage, tiny_inputs


@pytest.fixture
def server(tmp_path, postgres_db):
    """Yield the URL of an MLflow tracking server started by `make server` (PostgreSQL backend store)."""
    port = free_port()
    make = [
        "make",
        "-s",
        "server",
        f"BIN={Path(sys.executable).parent}",  # this interpreter's environment, built or not by make setup
        "STAMP=",
        f"PORT={port}",
        f"SERVER_DIR={tmp_path / 'server'}",
        f"BACKEND={postgres_db()}",
    ]
    log = open(tmp_path / "server.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(make, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    wait_until_up(url + "/health", proc, tmp_path / "server.log")
    try:
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # a throw-away server: nothing to shut down cleanly
        proc.wait(timeout=30)
        log.close()


def runs_of(client: MlflowClient, exp_id: str, parent_id: str) -> list:
    return client.search_runs([exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{parent_id}'")


def test_folds_and_a_two_process_study_log_every_run_to_the_tracking_server(tmp_path, server, postgres_db):
    overrides = [*tiny_inputs(tmp_path / "project"), f"mlflow.tracking_uri={server}"]
    finish(stage("train", overrides))
    study_db = postgres_db()
    # Trials of ten epochs: long enough that the two processes, started together, both get some.
    tune = [*overrides, f"tune.storage={study_db}", "tune.n_trials=4", "tune.max_epochs=10", "tune.fold=Trajectory1"]
    worker = stage("tune", [*tune, "tune.worker=true", f"hydra.run.dir={tmp_path / 'worker'}"])
    main = stage("tune", tune)
    finish(worker)
    finish(main)

    client = MlflowClient(tracking_uri=server)
    exp = client.get_experiment_by_name("st-beamsnet")
    assert exp.artifact_location.startswith("mlflow-artifacts:")  # stored by the server, not on this disk
    (pipeline,) = client.search_runs([exp.experiment_id], filter_string=f"tags.`{tracking.ROLE}` = 'parent'")
    folds = {r.data.params["fold"]: r for r in runs_of(client, exp.experiment_id, pipeline.info.run_id)}
    assert sorted(folds) == ["Trajectory1", "Trajectory2"]
    for name, run in folds.items():
        assert run.info.status == "FINISHED" and run.data.params["model.D"] == "16"
        assert run.data.metrics["test.st_beamsnet.rmse"] > 0 and "test.ma.rmse" in run.data.metrics
        assert len(client.get_metric_history(run.info.run_id, "val_loss")) == 2  # one per epoch
        names = {a.path for a in client.list_artifacts(run.info.run_id)}
        assert {"seed42.csv", "seed42.png", "best.ckpt", "model.ts"} <= names
        for folder in ("forecasts", "horizon"):  # what the server hands back is what the fold wrote
            path = "seed42.csv" if folder == "forecasts" else "horizon/seed42.csv"
            served = Path(client.download_artifacts(run.info.run_id, path, str(tmp_path / folder)))
            assert served.read_bytes() == (tmp_path / "project" / folder / name / "seed42.csv").read_bytes()

    (study_run,) = client.search_runs([exp.experiment_id], filter_string=f"tags.`{tracking.ROLE}` = 'study'")
    assert study_run.info.status == "FINISHED" and "best_val_loss" in study_run.data.metrics
    assert "heldout.tuned.rmse" in study_run.data.metrics
    assert {"summary.json", "best_params.yaml", "trials.csv"} <= {
        a.path for a in client.list_artifacts(study_run.info.run_id)
    }
    (name,) = optuna.get_all_study_names(study_db)
    trials = optuna.load_study(study_name=name, storage=study_db).get_trials()
    assert len({t.user_attrs["process"] for t in trials}) == 2, "both processes ran trials"
    children = runs_of(client, exp.experiment_id, study_run.info.run_id)
    assert sorted(int(r.data.params["trial"]) for r in children) == [t.number for t in trials]
    for run in children:
        assert run.info.status == "FINISHED" and run.data.tags["state"] in ("complete", "pruned")
        assert client.get_metric_history(run.info.run_id, "val_loss")
