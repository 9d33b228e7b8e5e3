"""The real pipeline: `dvc repro` on profile=tiny in a fresh git + DVC copy of the project."""
import json
import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
COPIED = ["conf", "pipeline", "src", "dvc.yaml", ".dvc/config", ".dvcignore", ".gitignore"]


def run(cmd: list[str], cwd: Path, check: bool = True) -> subprocess.CompletedProcess:
    """Run a command with the test's interpreter first on PATH (DVC stages call `python`)."""
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    done = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if check and done.returncode != 0:
        raise AssertionError(f"{' '.join(cmd)} failed:\n{done.stdout[-3000:]}\n{done.stderr[-3000:]}")
    return done


def make_project(dest: Path, overrides: list[str]) -> Path:
    """Return a fresh git + DVC copy of the project whose params.yaml composes `overrides`."""
    for name in COPIED:
        src = ROOT / name
        (dest / name).parent.mkdir(parents=True, exist_ok=True)
        if src.is_dir():
            shutil.copytree(src, dest / name, ignore=shutil.ignore_patterns("__pycache__"))
        else:
            shutil.copy(src, dest / name)
    run([sys.executable, "-m", "stbeamsnet.config", *overrides], dest)
    run(["git", "init", "-q"], dest)
    run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "add", "-A"], dest)
    run(["git", "-c", "user.email=t@t", "-c", "user.name=t", "commit", "-qm", "init"], dest)
    return dest


def dvc(project: Path, *args: str) -> str:
    return run([sys.executable, "-m", "dvc", *args], project).stdout


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    project = make_project(tmp_path_factory.mktemp("tiny"), ["profile=tiny"])
    log = dvc(project, "repro")
    return project, log


def test_repro_runs_every_stage_and_writes_the_contracts(tiny):
    project, log = tiny
    params = yaml.safe_load((project / "params.yaml").read_text())
    folds = params["split"]["test_missions"]
    for stage in ["simulate", "ingest", "dataset", "split", *[f"train@{f}" for f in folds], "evaluate"]:
        assert f"Running stage '{stage}'" in log
    metrics = json.loads((project / "reports/metrics.json").read_text())
    assert sorted(metrics["folds"]) == sorted(folds)
    methods = {"st_beamsnet", "ma", "last", "linear"}
    assert set(metrics["overall"]) == methods
    for fold in folds:
        table = pd.read_csv(project / "reports/predictions" / f"{fold}.csv")
        assert list(table.columns[:5]) == ["mission", "t_s", "vx_true", "vy_true", "vz_true"]
        for m in methods:
            assert {f"{m}_vx", f"{m}_vy", f"{m}_vz"} <= set(table.columns)
        assert set(table["mission"]) == {fold}
        samples_per_mission = int(params["simulate"]["duration_s"]) // params["outage"]["period_s"]
        assert abs(len(table) - samples_per_mission) <= 1
        assert (project / "models" / fold / "best.ckpt").exists()
    shown = dvc(project, "metrics", "show")
    assert "overall.ma.rmse" in shown or "ma.rmse" in shown


def test_second_repro_does_nothing(tiny):
    project, _ = tiny
    log = dvc(project, "repro")
    assert "Running stage" not in log


def test_noise_change_reruns_dataset_and_split_only(tiny):
    project, _ = tiny
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["dataset"]["noise"]["std_mps"] = 0.05
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    log = dvc(project, "repro", "split")
    ran = [line.split("'")[1] for line in log.splitlines() if line.startswith("Running stage")]
    assert ran == ["dataset", "split"]


def test_mlflow_has_a_parent_with_one_child_per_fold(tiny):
    project, _ = tiny
    params = yaml.safe_load((project / "params.yaml").read_text())
    with sqlite3.connect(project / "mlflow.db") as db:
        parents = db.execute("select run_uuid from tags where key = 'stbeamsnet.role' and value = 'parent'").fetchall()
        children = db.execute("select t.value from tags t where t.key = 'mlflow.parentRunId'").fetchall()
        epochs = db.execute("select count(*) from metrics where key = 'val_loss'").fetchone()[0]
    assert len(parents) == 1
    assert [c[0] for c in children] == [parents[0][0]] * len(params["split"]["test_missions"])
    assert epochs >= len(params["split"]["test_missions"])
