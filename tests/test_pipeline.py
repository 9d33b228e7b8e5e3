"""The real pipeline: `dvc repro` on profile=tiny in a fresh git + DVC copy of the project."""

import dataclasses
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from stbeamsnet.evaluation.baselines import BASELINES
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.navigation.consistency import nees_bounds

pytestmark = pytest.mark.slow  # each test runs `dvc repro` in a fresh project

ROOT = Path(__file__).resolve().parents[1]
COPIED = ["conf", "pipeline", "src", "dvc.yaml", ".dvc/config", ".dvcignore", ".gitignore", "reports/calibration.json"]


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
    done = run([sys.executable, "-m", "dvc", "repro"], project)
    return project, done.stdout + done.stderr


def test_repro_runs_every_stage_and_writes_the_contracts(tiny):
    project, log = tiny
    params = yaml.safe_load((project / "params.yaml").read_text())
    folds, seeds = params["split"]["test_missions"], params["train"]["seeds"]
    paper_seeds = params["paper_setup"]["seeds"]
    for stage in ["simulate", "ingest", "dataset", "split", "train", "evaluate", "navigate", "tune", "report"]:
        assert f"Running stage '{stage}'" in log
    # Lightning's own lines, less its advert, and each once: by its handler, not again by Hydra's root handler.
    assert log.count("GPU available") == log.count("INFO: GPU available") > 0 and "litlogger" not in log
    metrics = json.loads((project / "reports/metrics.json").read_text())
    assert sorted(metrics["folds"]) == sorted(folds)
    methods = {"st_beamsnet", "st_beamsnet_ens", "st_beamsnet_ma", "st_beamsnet_turn", "st_beamsnet_paper", *BASELINES}
    methods |= {"kf", "ma_turn", "oracle"}
    assert (
        set(metrics["overall"])
        == methods
        == set(metrics["verdict"]["overall"])
        == set(metrics["paper_protocol"]["overall"])
    )
    # One score per seed: each combination is of each seed's network.
    for network in ("st_beamsnet", "st_beamsnet_ma", "st_beamsnet_turn"):
        assert len(metrics["verdict"]["overall"][network]["per_seed_rmse"]) == len(seeds)
    # Every method with a standard deviation is scored on it, its coverage a share of the rows.
    sigma = metrics["uncertainty"]
    assert set(sigma) == {
        "st_beamsnet",
        "st_beamsnet_ma",
        "st_beamsnet_turn",
        "st_beamsnet_paper",
        "ma",
        "kf",
        "ma_turn",
    }
    assert all(0 < s["coverage_68"]["pooled"] < s["coverage_95"]["pooled"] <= 1 for s in sigma.values())
    horizon = json.loads((project / "reports/horizon.json").read_text())
    assert horizon["steps"] == list(range(1, params["horizon"]["max_s"] + 1)) and horizon["nav_frame"]
    assert set(horizon["methods"]) == methods and sorted(horizon["folds"]) == sorted(folds)
    # Every track through every outage length; on simulated missions the true DVL's floor is near zero.
    nav = json.loads((project / "reports/navigation.json").read_text())
    tracks = ["st_beamsnet", "st_beamsnet_ma", "st_beamsnet_turn", "st_beamsnet_paper", "ma", "ma_turn", "ins", "dvl"]
    assert list(nav["tracks"]) == tracks
    longest = str(params["navigate"]["outage_s"][-1])
    assert nav["tracks"]["dvl"][longest]["final_m"] < 0.2 * nav["tracks"]["ins"][longest]["final_m"]
    for network in ("st_beamsnet", "st_beamsnet_ma", "st_beamsnet_turn"):
        assert nav["tracks"][network][longest]["outages"] == len(seeds) * nav["tracks"]["ins"][longest]["outages"]
    # Each fold's position covariance scaled per step and track, by its validation missions' tracks.
    assert sorted(nav["nees_scales"]) == sorted(folds)
    for scales in nav["nees_scales"].values():
        assert set(scales) == set(tracks)
        assert all(len(s) == params["horizon"]["max_s"] and min(s) > 0 for s in scales.values())
    assert all("nees_raw" in v[longest] for v in nav["tracks"].values())
    for v in nav["tracks"].values():  # bounds of the rows' effective number of independent outages
        assert 1 <= v[longest]["independent_outages"] <= v[longest]["outages"]
        assert v[longest]["nees_bounds"] == pytest.approx(nees_bounds(v[longest]["independent_outages"]))
    # The adaptive filter as configured (the report says so below).
    assert nav["adaptive"] is params["navigate"]["adaptive"] is True
    # Each track's speed RMSE at every step, as the forecasters': the true DVL's far below the INS's at the end.
    assert all(len(v["speed_rmse_mps"]) == params["horizon"]["max_s"] for v in nav["tracks"].values())
    assert nav["tracks"]["dvl"]["speed_rmse_mps"][-1] < 0.5 * nav["tracks"]["ins"]["speed_rmse_mps"][-1]
    assert nav["tracks"]["ins"]["speed_rmse_mps"][0] == pytest.approx(horizon["methods"]["kf"]["rmse"][0], rel=1e-6)
    report = (project / "reports/report.md").read_text()
    assert "## Noise floor" in report and "## Longer outages" in report and "## What the error costs" in report
    assert "## How sure each forecast is" in report and "figures/reliability.png" in report
    assert "navigate.adaptive" in report and "predictive factor" in report
    # Every run's sigmas at its missions' own level: its validation scores keep c and nu0, and the report says so.
    nu0 = params["evaluate"]["prior_epochs"]
    scores = json.loads((project / "reports/fold_metrics" / folds[0] / f"seed{seeds[0]}.validation.json").read_text())
    assert scores["prior_epochs"] == nu0 and {"st_beamsnet", "st_beamsnet_turn", "ma", "kf"} <= set(
        scores["residual_variance"]
    )
    assert f"a prior worth {nu0:g} epochs" in report
    assert "## Navigating through the outage" in report and "figures/navigation_plan.png" in report
    assert report.startswith(
        "# ST-BeamsNet: forecasts during complete DVL outages (tiny profile, simulated missions)\n"
    )
    for fold in folds:
        table = pd.read_csv(project / "reports/predictions" / f"{fold}.csv")
        assert list(table.columns[:5]) == ["mission", "t_s", "vx_true", "vy_true", "vz_true"]
        for m in methods:
            assert {f"{m}_vx", f"{m}_vy", f"{m}_vz"} <= set(table.columns)
        assert set(table["mission"]) == {fold}
        samples_per_mission = int(params["simulate"]["duration_s"]) // params["outage"]["period_s"]
        assert abs(len(table) - samples_per_mission) <= 1
        for name in [f"seed{s}" for s in seeds] + [f"paper_seed{s}" for s in paper_seeds]:
            assert (project / "models" / fold / name / "best.ckpt").exists()
            exported = name == f"seed{seeds[0]}"  # train.export: first; the paper setup's: none
            for file in ("model.ts", "model.onnx"):
                assert (project / "models" / fold / name / file).exists() == exported, (fold, name, file)
            drawn = pd.read_csv(project / "reports/forecasts" / fold / f"{name}.csv")
            assert sorted(set(drawn["draw"])) == list(range(params["evaluate"]["noise_draws"]))
            assert len(drawn) == len(table) * params["evaluate"]["noise_draws"]
            long = pd.read_csv(project / "reports/horizon" / fold / f"{name}.csv")
            assert set(long["mission"]) == {fold} and long["step"].max() == params["horizon"]["max_s"]
    shown = dvc(project, "metrics", "show")
    assert "overall.ma.rmse" in shown or "ma.rmse" in shown


def test_second_repro_does_nothing(tiny):
    project, _ = tiny
    log = dvc(project, "repro")
    assert "Running stage" not in log


def test_an_added_seed_reruns_the_train_stage_and_the_verdict_and_nothing_before(tiny):
    project, _ = tiny
    text = (project / "params.yaml").read_text()
    params = yaml.safe_load(text)
    params["train"]["seeds"] = [*params["train"]["seeds"], 7]
    params["paper_setup"]["seeds"] = [*params["paper_setup"]["seeds"], 7]
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = dvc(project, "status")
    finally:
        (project / "params.yaml").write_text(text)
    stale = {line[:-1] for line in status.splitlines() if line.endswith(":") and not line[0].isspace()}
    assert {"train", "evaluate"} <= stale and not stale & {"simulate", "ingest", "dataset", "split"}


def test_the_runs_of_one_process_side_by_side_give_what_each_gives_alone(tiny, tmp_path):
    """train.jobs=2 forks workers that train a fold's runs two at a time: each run's numbers are its own."""
    project, _ = tiny
    alone = tmp_path / "alone"
    alone.mkdir()
    run(
        [
            sys.executable,
            "-m",
            "pipeline.train",
            "--config-dir",
            ".",
            "--config-name",
            "params",
            "train.fold=Trajectory2",
            "train.seed=43",
            "train.jobs=1",
            "train.export=none",
            f"paths.models={alone}/models",
            f"paths.forecasts={alone}/forecasts",
            f"paths.horizon={alone}/horizon",
            f"paths.fold_metrics={alone}/fold_metrics",
            f"mlflow.tracking_uri=sqlite:///{alone}/mlflow.db",  # the fixture's store keeps its one execution
            "hydra.run.dir=outputs/alone",
        ],
        project,
    )
    for folder in ("forecasts", "horizon"):
        together = (project / "reports" / folder / "Trajectory2" / "seed43.csv").read_text()
        assert (alone / folder / "Trajectory2" / "seed43.csv").read_text() == together


# TrainConfig keys that a stage's command line sets, or that leave the trained weights as they are
NOT_PARAMS = {"fold", "seed", "setup", "seeds", "resume", "jobs"}


@pytest.mark.parametrize("stage", ["train", "tune"])
def test_every_training_setting_is_a_param_of_the_stages_that_train(stage):
    """A train.* key missing from a stage's params would leave its outputs standing when the key changes."""
    listed = yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"][stage]["params"]
    keys = {f.name for f in dataclasses.fields(TrainConfig)} - NOT_PARAMS - ({"export"} if stage == "tune" else set())
    missing = sorted(k for k in keys if f"train.{k}" not in listed and "train" not in listed)
    assert missing == []


def test_a_rollout_change_makes_every_training_entry_stale(tiny):
    project, _ = tiny
    text = (project / "params.yaml").read_text()
    params = yaml.safe_load(text)
    params["train"]["rollout"] = 0.5 if params["train"]["rollout"] != 0.5 else 0.25
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        status = dvc(project, "status")
    finally:
        (project / "params.yaml").write_text(text)
    stale = {line[:-1] for line in status.splitlines() if line.endswith(":") and not line[0].isspace()}
    assert {"train", "tune"} <= stale and not stale & {"simulate", "ingest", "dataset", "split"}


def test_noise_change_reruns_dataset_and_split_only(tiny):
    project, _ = tiny
    params = yaml.safe_load((project / "params.yaml").read_text())
    params["dataset"]["noise"]["std_mps"] = 0.05
    (project / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    log = dvc(project, "repro", "split")
    ran = [line.split("'")[1] for line in log.splitlines() if line.startswith("Running stage")]
    assert ran == ["dataset", "split"]


def test_mlflow_has_a_parent_with_one_child_per_fold_and_seed(tiny):
    project, _ = tiny
    params = yaml.safe_load((project / "params.yaml").read_text())
    with sqlite3.connect(project / "mlflow.db") as db:
        parents = db.execute("select run_uuid from tags where key = 'stbeamsnet.role' and value = 'parent'").fetchall()
        children = db.execute(
            "select p.value from tags p join tags r on p.run_uuid = r.run_uuid "
            "where p.key = 'mlflow.parentRunId' and r.key = 'stbeamsnet.role' "
            "and r.value = 'child'"
        ).fetchall()
        epochs = db.execute("select count(*) from metrics where key = 'val_loss'").fetchone()[0]
        # The navigate stage's curves on the parent: one value per outage step, MLflow's step.
        speed_steps = db.execute(
            "select count(distinct step) from metrics where key = 'navigate.st_beamsnet.speed_rmse_mps' "
            "and run_uuid = ?",
            (parents[0][0],),
        ).fetchone()[0]
        registered = db.execute(  # the versions registered by the pipeline parent's children
            "select f.value, s.value, m.value from model_versions v "
            "join model_version_tags f on f.name = v.name and f.version = v.version and f.key = 'fold' "
            "join model_version_tags s on s.name = v.name and s.version = v.version and s.key = 'seed' "
            "join model_version_tags m on m.name = v.name and m.version = v.version and m.key = 'method' "
            "join tags p on p.run_uuid = v.run_id and p.key = 'mlflow.parentRunId' "
            "join tags r on r.run_uuid = p.value and r.key = 'stbeamsnet.role' and r.value = 'parent'"
        ).fetchall()
    assert len(parents) == 1
    first = str(params["train"]["seeds"][0])  # only the first seed of each fold exports (train.export)
    assert sorted(registered) == [(fold, first, "st_beamsnet") for fold in sorted(params["split"]["test_missions"])]
    entries = len(params["split"]["test_missions"]) * (
        len(params["train"]["seeds"]) + len(params["paper_setup"]["seeds"])
    )
    assert [c[0] for c in children] == [parents[0][0]] * entries  # a child per fold x seed, in one parent
    assert epochs >= len(params["split"]["test_missions"])
    assert speed_steps == params["horizon"]["max_s"]


REAL = ROOT.parent / "shared" / "data" / "snapir-akit"


ENTRY = "train"


@pytest.fixture(scope="module")
def one_fold(tmp_path_factory):
    """A project of the one fold and seed the interruption tests watch (and the paper setup's run), its data made.

    A run depends on its own fold and seed alone, so it ends as the whole tiny project's does. The interrupted
    training (first in this file) trains the fold; the killed tune stage's test takes it as it is, or trains it
    when it runs alone.
    """
    overrides = ["profile=tiny", "split.test_missions=[Trajectory1]", "train.seeds=[42]", "tune.n_trials=4"]
    project = make_project(tmp_path_factory.mktemp("one_fold"), overrides)
    dvc(project, "repro", "split")
    return project


def test_interrupted_training_leaves_nothing_done_and_finishes_the_same(tiny, one_fold, tmp_path):
    # Interrupted twice: Ctrl-C (SIGINT), then, once it has resumed and written a checkpoint of its own, SIGKILL,
    # which leaves no chance to clean up.
    project = one_fold
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    ckpt = project / "models" / "Trajectory1" / "seed42" / "last.ckpt"
    done = [Path("reports/fold_metrics/Trajectory1/seed42.json"), Path("reports/forecasts/Trajectory1/seed42.csv")]
    for sig in (signal.SIGINT, signal.SIGKILL):
        before = ckpt.stat().st_mtime_ns if ckpt.exists() else None
        output = tmp_path / f"interrupted-{sig.name}.log"
        with open(output, "w") as out:
            proc = subprocess.Popen(
                [sys.executable, "-m", "dvc", "repro", ENTRY],
                cwd=project,
                env=env,
                start_new_session=True,
                stdout=out,
                stderr=subprocess.STDOUT,
            )
        deadline = time.time() + 120
        while time.time() < deadline and proc.poll() is None:
            if ckpt.exists() and ckpt.stat().st_mtime_ns != before:  # a checkpoint of this run
                break
            time.sleep(0.05)
        assert proc.poll() is None, output.read_text()[-3000:]
        os.killpg(proc.pid, sig)
        proc.wait(timeout=60)
        assert proc.returncode != 0 and not any((project / p).exists() for p in done), output.read_text()[-3000:]
        assert ENTRY in dvc(project, "status", ENTRY)  # DVC does not take the killed entry as done
    log = dvc(project, "repro", ENTRY)
    assert f"Running stage '{ENTRY}'" in log
    uninterrupted, _ = tiny  # the entry resumed from its last checkpoint ends as the uninterrupted one did
    for p in done:
        assert (project / p).read_text() == (uninterrupted / p).read_text()


def test_hydra_multirun_sweeps_each_combination_without_touching_dvc_outs(tiny):
    project, _ = tiny
    before = {p: p.read_bytes() for p in (project / "reports" / "predictions").glob("*.csv")}
    run(
        [
            sys.executable,
            "-m",
            "pipeline.train",
            "-m",
            "model.D=8,16",
            "train.fold=Trajectory1",
            "train.seeds=[42]",  # one training per job, and no onboard export: the sweep is what is tested
            "train.export=none",
            "hydra.sweep.dir=outputs/multirun/test",
        ],
        project,
    )
    jobs = sorted((project / "outputs" / "multirun" / "test").glob("[0-9]"))
    assert [j.name for j in jobs] == ["0", "1"]
    for job in jobs:
        metrics = json.loads((job / "reports" / "metrics.json").read_text())
        assert list(metrics["folds"]) == ["Trajectory1"]
    assert {p: p.read_bytes() for p in (project / "reports" / "predictions").glob("*.csv")} == before
    with sqlite3.connect(project / "mlflow.db") as db:
        names = [r[0] for r in db.execute("select name from runs where name like 'sweep %'")]
    assert sorted(names) == sorted(
        [f"sweep model.D={d} train.fold=Trajectory1 train.seeds=[42] train.export=none" for d in (8, 16)]
    )


def trial_states(db: Path) -> dict[int, str]:
    """Return {trial number: state} read from an Optuna SQLite storage, {} while it is not there yet.

    A running trial counts as RUNNING once its parameters are drawn, so a kill then leaves a retry
    that must reuse them.
    """
    if not db.exists():
        return {}
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=1) as con:
            rows = con.execute(
                "select t.number, t.state, count(p.param_id) from trials t left join trial_params p "
                "on p.trial_id = t.trial_id group by t.trial_id"
            ).fetchall()
    except sqlite3.OperationalError:  # the schema is being created
        return {}
    return {n: "DRAWING" if state == "RUNNING" and not drawn else state for n, state, drawn in rows}


def test_killed_tune_stage_resumes_through_dvc_repro_keeping_finished_trials(one_fold):
    import optuna

    # The tune stage compares its fold's first configured run: that fold and seed alone are trained first.
    project = one_fold
    dvc(project, "repro", "train")
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "dvc", "repro", "tune"],
        cwd=project,
        env=env,
        start_new_session=True,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    db = project / "reports" / "tuning" / "study.db"
    deadline = time.time() + 180
    while time.time() < deadline and proc.poll() is None:  # kill it inside a trial after the first
        states = trial_states(db)
        if "COMPLETE" in states.values() and "RUNNING" in states.values():
            break
        time.sleep(0.02)
    assert proc.poll() is None, "the tune stage ended before it could be killed"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait(timeout=60)
    url = f"sqlite:///{db}"
    (name,) = optuna.get_all_study_names(url)
    before = {t.number: t for t in optuna.load_study(study_name=name, storage=url).get_trials()}
    killed = [n for n, t in before.items() if t.state == optuna.trial.TrialState.RUNNING]
    assert len(killed) == 1 and not (project / "reports" / "tuning" / "summary.json").exists()
    assert "tune" in dvc(project, "status")

    log = dvc(project, "repro", "tune")
    assert "Running stage 'tune'" in log
    trials = optuna.load_study(study_name=name, storage=url).get_trials()
    states = [t.state for t in trials]
    assert states.count(optuna.trial.TrialState.FAIL) == 1 and trials[killed[0]].state.name == "FAIL"
    assert sum(s.is_finished() for s in states) - 1 == 4  # n_trials finished, beside the killed one
    retry = [t for t in trials if t.system_attrs.get("failed_trial") == killed[0]]
    drawn = before[killed[0]].params  # what the killed trial had drawn is reused, the rest drawn anew
    assert drawn and len(retry) == 1 and drawn.items() <= retry[0].params.items()
    for n, t in before.items():  # finished work is never lost nor redone
        if t.state.is_finished():
            assert trials[n].state == t.state and trials[n].value == t.value
    summary = json.loads((project / "reports" / "tuning" / "summary.json").read_text())
    assert summary["trials"]["complete"] + summary["trials"]["pruned"] == 4
    assert "Data and pipelines are up to date" in dvc(project, "status", "tune")


@pytest.mark.parametrize(
    "override, message",
    [
        (
            "tune.storage=postgresql://me:secret@127.0.0.1:9/x",
            "tune.storage: cannot open postgresql://***@127.0.0.1:9/x",
        ),
        ("mlflow.tracking_uri=http://127.0.0.1:9", "mlflow.tracking_uri: http://127.0.0.1:9 is unreachable"),
        ("tune.fold=Trajectory7", "tune.fold: Trajectory7 is not a fold"),
    ],
)
def test_bad_tune_settings_fail_before_any_trial_and_touch_nothing(tiny, override, message):
    project, _ = tiny
    tuning_dir = project / "reports" / "tuning"
    before = {p: p.read_bytes() for p in tuning_dir.iterdir() if p.is_file()}
    done = run(
        [
            sys.executable,
            "-m",
            "pipeline.tune",
            "--config-dir",
            ".",
            "--config-name",
            "params",
            override,
            "hydra.run.dir=outputs/bad",
        ],
        project,
        check=False,
    )
    assert done.returncode != 0 and "Traceback" not in done.stderr
    assert message in done.stderr + done.stdout
    assert {p: p.read_bytes() for p in tuning_dir.iterdir() if p.is_file()} == before


def test_a_stage_that_got_sigint_never_exits_0_even_if_a_library_swallowed_it():
    swallowing = (
        "import os, signal, time, pipeline\n"
        "try:\n    os.kill(os.getpid(), signal.SIGINT)\n    time.sleep(5)\n"
        "except KeyboardInterrupt:\n    pass\n"
        "print('carried on')\n"
    )
    done = subprocess.run([sys.executable, "-c", swallowing], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert done.stdout == "carried on\n" and done.returncode == 128 + signal.SIGINT
    plain = subprocess.run(
        [sys.executable, "-c", "import pipeline; print('done')"], cwd=ROOT, capture_output=True, text=True, timeout=60
    )
    assert plain.stdout == "done\n" and plain.returncode == 0
