"""Hydra launchers: a sweep's jobs in parallel processes (joblib), each with its folder, runs and thread budget;
DVC's experiment queue running two experiments at a time."""

import json
import time

import pytest
from mlflow.tracking import MlflowClient

from stbeamsnet import tracking
from stbeamsnet.config import job_threads
from tiny_project import finish, stage, tiny_inputs


def test_parallel_jobs_split_the_cores_and_a_job_never_gets_more_than_asked():
    assert job_threads(2, None, cpus=2) == 2  # one job at a time (the basic launcher, SLURM nodes)
    assert job_threads(2, 2, cpus=2) == 1
    assert job_threads(2, -1, cpus=2) == 1  # joblib's n_jobs=-1: one job per core
    assert job_threads(4, 3, cpus=16) == 4
    assert job_threads(8, 4, cpus=2) == 1


def test_a_joblib_sweep_runs_its_two_jobs_side_by_side_in_processes_of_their_own(tmp_path):
    overrides = tiny_inputs(tmp_path, test_missions=("Trajectory1",), relative_outs=True)
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    tracking.client(uri).create_experiment("st-beamsnet", artifact_location=(tmp_path / "artifacts").as_uri())
    sweep = [*overrides, f"mlflow.tracking_uri={uri}", "train.threads=2", "hydra/launcher=joblib"]
    out = finish(stage("train", ["-m", *sweep, "hydra.launcher.n_jobs=2", "model.b=1,2"]))
    assert "Joblib.Parallel(n_jobs=2" in out

    for job, b in (("0", 1), ("1", 2)):  # each job in its own folder under the sweep's
        folder = tmp_path / "multirun" / job
        assert (folder / "reports" / "predictions" / "Trajectory1.csv").exists()
        assert (folder / "models" / "Trajectory1" / "seed42" / "model.ts").exists()
        assert f"model.b={b}" in (folder / ".hydra" / "overrides.yaml").read_text()
    client = MlflowClient(tracking_uri=uri)
    exp = client.get_experiment_by_name("st-beamsnet")
    runs = client.search_runs([exp.experiment_id], filter_string=f"tags.`{tracking.ROLE}` = 'child'")
    assert sorted(r.data.params["model.b"] for r in runs) == ["1", "2"]
    assert all(r.info.status == "FINISHED" and "test.st_beamsnet.rmse" in r.data.metrics for r in runs)
    parents = {r.data.tags["mlflow.parentRunId"] for r in runs}
    assert len(parents) == 2  # a parent run per job, one child (the fold) in each
    assert len({r.data.tags[tracking.PROCESS] for r in runs}) == 2, "the jobs ran in different processes"
    assert all(r.data.params["train.threads"] == "1" for r in runs)  # 2 cores / 2 jobs


@pytest.mark.slow
def test_queued_dvc_experiments_run_two_at_a_time(tmp_path):
    # Two experiments side by side, each up to one training entry, in a fresh git + DVC project.
    from test_pipeline import dvc, make_project

    project = make_project(tmp_path / "project", ["profile=tiny"])
    uri = f"mlflow.tracking_uri=sqlite:///{tmp_path / 'mlflow.db'}"  # the queued copies' own go with them
    # -S composes params.yaml anew from conf/: without profile=tiny an experiment is the default profile.
    for b in (1, 2):
        settings = ["-S", "profile=tiny", "-S", f"model.b={b}", "-S", "train.jobs=1", "-S", uri]
        one = ["-S", "split.test_missions=[Trajectory1]", "-S", "train.seeds=[42]", "-S", "tune.fold=Trajectory1"]
        dvc(project, "exp", "run", "--queue", "-n", f"b{b}", *settings, *one, "train")
    dvc(project, "queue", "start", "-j", "2")
    deadline = time.monotonic() + 1200
    while "Running" in (status := dvc(project, "queue", "status")) or "Queued" in status:
        assert time.monotonic() < deadline, status
        time.sleep(5)
    assert status.count("Success") == 2, status
    shown = json.loads(dvc(project, "exp", "show", "--json"))
    names = [e["name"] for commit in shown for e in (commit.get("experiments") or []) if e.get("name")]
    assert sorted(names) == ["b1", "b2"], names
