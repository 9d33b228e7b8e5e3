"""The Optuna stage: dependent draws, storage, pruning, resume after SIGKILL, three workers with one killed on
SQLite, the journal file and PostgreSQL, no leakage."""

import hashlib
import json
import math
import multiprocessing
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
import warnings
from dataclasses import fields, replace
from pathlib import Path

import numpy as np
import optuna
import pandas as pd
import pytest
import yaml
from optuna.storages import RetryHeartbeatStaleTrialCallback
from optuna.trial import TrialState

from stbeamsnet import plots, tracking
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows
from stbeamsnet.data.samples import concat
from stbeamsnet.data.split import fit_stats, fold_samples, make_folds, make_split
from stbeamsnet.errors import ConfigError
from stbeamsnet.evaluation.baselines import BASELINES
from stbeamsnet.evaluation.forecasts import noise_draws, predictions_table, table_metrics
from stbeamsnet.io import write_json
from stbeamsnet.model.network import ModelConfig, check_config
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.tuning import trials as tuning_trials
from stbeamsnet.tuning.results import importances, sync_tracking, trial_counts, trials_table
from stbeamsnet.tuning.runs import open_tracking
from stbeamsnet.tuning.settings import Objective, TuneConfig, check_settings, pick_fold
from stbeamsnet.tuning.space import SpaceConfig, alpha_bounds, check_space, suggest
from stbeamsnet.tuning.storage import open_storage, open_study, study_name
from stbeamsnet.tuning.trials import COUNTED, counted, run_trials
from tables import mission_table, save_dataset

ROOT = Path(__file__).resolve().parents[2]
MISSIONS = ["Trajectory1", "Trajectory2", "Trajectory3"]
WINDOW = 8
BASE = ModelConfig(alpha=1, beta=1, gamma=1, D=8, h=2, ffe=16, b=1, k=1)
SPACE = SpaceConfig(alpha=(1, 2), beta=(1, 1), D=(8, 16), h=(1, 2), ffe=(8, 16), b=(1, 1), k=(1, 2), lr=(1e-3, 1e-2))
NO_PRUNING = dict(prune_startup_trials=1000, heartbeat_s=1)


@pytest.fixture(scope="module")
def mlflow_store(tmp_path_factory):
    """Return an empty MLflow SQLite store: creating its tables takes seconds, copying it does not."""
    path = tmp_path_factory.mktemp("mlflow") / "mlflow.db"
    tracking.experiment_id(tracking.client(f"sqlite:///{path}"), "tests")
    return path


@pytest.fixture
def study_dir(tmp_path, mlflow_store):
    """Return a folder for a study, with its MLflow store in place."""
    shutil.copy(mlflow_store, tmp_path / "mlflow.db")
    return tmp_path


def make_samples(poison: str | None = None) -> dict:
    """Return three small missions; `poison` fills one mission's arrays with NaN."""
    parts = [
        build_windows(
            mission_table(40, window=WINDOW, seed=i, offset=0.1 * i),
            m,
            DatasetConfig(),
            OutageConfig(),
            np.random.default_rng(i),
            window=WINDOW,
        )
        for i, m in enumerate(MISSIONS)
    ]
    samples = concat(parts)
    if poison is not None:
        rows = samples["mission"] == poison
        for name in ("imu", "dvl_past", "target"):
            samples[name][rows] = np.nan
    return samples


def make_objective(samples: dict, max_epochs: int = 2) -> tuple[Objective, dict]:
    """Return the objective of fold Trajectory1 (fit Trajectory3, validation Trajectory2) and its test samples."""
    fold = make_folds(MISSIONS, ["Trajectory1"], 1)[0]
    train, val, test = fold_samples(samples, fold, "all")
    stats = fit_stats(train["imu"], train["target"])
    cfg = TrainConfig(target="residual", batch_size=16, max_epochs=max_epochs, patience=100, threads=1)
    return Objective(train, val, stats, BASE, cfg, seed=0), test


def open_all(folder: Path, tune: TuneConfig, objective: Objective, storage: str | None = None):
    """Return (storage, study, tracking) of the test study in `folder`."""
    store = open_storage(storage, folder / "study.db", tune.heartbeat_s)
    study, created = open_study(store, study_name(tune, objective), tune)
    track = open_tracking(f"sqlite:///{folder / 'mlflow.db'}", "tests", study, {"test": 1}, created)
    return store, study, track


def worker_main(args: str) -> None:
    """Run trials of the test study in a separate process (the SIGKILL and two-worker tests start this)."""
    a = json.loads(args)
    objective, _ = make_objective(make_samples(), max_epochs=a["max_epochs"])
    no_pruning = {**NO_PRUNING, "heartbeat_s": a.get("heartbeat_s", 1)}
    tune = TuneConfig(n_trials=a["n_trials"], max_epochs=a["max_epochs"], space=SPACE, **no_pruning)
    if a.get("barrier"):  # open the storage (maybe not there yet) and run trials with the others at once
        Path(a["barrier"] + f".ready{os.getpid()}").touch()
        while not Path(a["barrier"]).exists():
            time.sleep(0.001)
    _, study, track = open_all(Path(a["dir"]), tune, objective, a.get("storage"))
    run_trials(study, objective, tune, track, wait=a["wait"])


# The workers fork from one server process that has imported the project's tuning modules (torch, Lightning,
# Optuna, MLflow) once: each is a process of its own, killed, stopped and timed as another machine's would be,
# without paying the 7 to 8 s of imports again; the server starts clean, holding none of the test process's
# connections. Named by package: Python 3.11's server does not take the tests' sys.path, only each worker does.
FORKSERVER = multiprocessing.get_context("forkserver")
FORKSERVER.set_forkserver_preload(
    ["stbeamsnet.tuning.trials", "stbeamsnet.tuning.runs", "stbeamsnet.tuning.storage", "stbeamsnet.data.dataset"]
)


def _worker(folder: str, args: str, log: str) -> None:
    os.chdir(folder)
    with open(log, "w") as out:  # the process's stdout and stderr, trial lines and tracebacks alike
        os.dup2(out.fileno(), 1)
        os.dup2(out.fileno(), 2)
    worker_main(args)


def start_worker(folder: Path, **args) -> multiprocessing.Process:
    """Start a worker process running trials of the test study in `folder` (worker_main); its output goes to the
    file `output(worker)` reads."""
    log = folder / f"worker{len(list(folder.glob('worker*.log')))}.log"
    log.touch()
    worker = FORKSERVER.Process(target=_worker, args=(str(folder), json.dumps({"dir": str(folder), **args}), str(log)))
    worker.daemon = True  # never outlives a failed test
    worker.start()
    worker.log = log
    return worker


def output(worker: multiprocessing.Process) -> str:
    """Return what a worker has printed so far."""
    return worker.log.read_text()


def children(folder: Path) -> dict[int, dict]:
    """Return {trial number: {state tag, status, val_loss steps}} of the MLflow runs nested in the study run."""
    with sqlite3.connect(folder / "mlflow.db") as db:
        parents = db.execute("select run_uuid from tags where key = ? and value = 'study'", (tracking.ROLE,)).fetchall()
        assert len(parents) == 1
        runs = db.execute(
            "select run_uuid from tags where key = 'mlflow.parentRunId' and value = ?", (parents[0][0],)
        ).fetchall()
        out = {}
        for (run,) in runs:
            number = int(_one(db, "select value from params where run_uuid = ? and key = 'trial'", run))
            assert number not in out, f"trial {number} has two MLflow runs"
            out[number] = {
                "state": _one(db, "select value from tags where run_uuid = ? and key = 'state'", run),
                "status": _one(db, "select status from runs where run_uuid = ?", run),
                "steps": [
                    s
                    for (s,) in db.execute(
                        "select step from metrics where run_uuid = ? and key = 'val_loss' order by step", (run,)
                    )
                ],
            }
    return out


def _one(db, sql: str, run: str):
    return db.execute(sql, (run,)).fetchone()[0]


# --- the space -------------------------------------------------------------------------------------


def test_every_draw_builds_a_model_and_dependent_keys_cover_their_valid_choices():
    space = SpaceConfig(
        alpha=(1, 5), beta=(1, 3), D=(12, 16, 48), h=(1, 2, 3, 8), ffe=(8,), b=(1, 2), k=(1, 2), lr=(1e-4, 1e-2)
    )
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=0))
    drawn = []
    for _ in range(300):
        trial = study.ask()
        model, lr = suggest(trial, space, BASE, 1e-3, WINDOW, 3)
        study.tell(trial, 0.0)
        check_config(model, WINDOW, 3)
        drawn.append((model, lr))
    alphas = {m.alpha for m, _ in drawn}
    pairs = {(m.alpha, m.beta) for m, _ in drawn}
    heads = {(m.D, m.h) for m, _ in drawn}
    assert alphas == {1, 2, 3}  # 3 past DVL vectors hold a kernel of at most 3
    assert pairs == {(a, b) for a in (1, 2, 3) for b in range(1, a + 1)}
    assert heads == {(12, 1), (12, 2), (12, 3), (16, 1), (16, 2), (16, 8), (48, 1), (48, 2), (48, 3), (48, 8)}
    assert all(1e-4 <= lr <= 1e-2 for _, lr in drawn)
    # The divisors of D differ between the D choices, so h is a separate parameter per D.
    assert {"h|D=12", "h|D=16", "h|D=48"} <= {name for t in study.trials for name in t.params}


def test_patch_size_shrinks_the_alpha_range_and_fixed_keys_keep_model_values():
    space = SpaceConfig(alpha=(1, 4), beta=None, D=None, h=None, ffe=None, b=None, k=None, lr=None)
    base = replace(BASE, dvl_gamma=2)
    assert alpha_bounds(space, base, WINDOW, 3) == (1, 2)  # ceil(3 / 2) patches in the DVL branch
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    models = [suggest(study.ask(), space, base, 5e-4, WINDOW, 3) for _ in range(20)]
    assert {m.alpha for m, _ in models} == {1, 2}
    assert all(replace(m, alpha=1) == replace(base, alpha=1) and lr == 5e-4 for m, lr in models)


@pytest.mark.parametrize(
    "space, message",
    [
        (SpaceConfig(*[None] * 8), r"tune\.space: empty"),
        (replace(SPACE, D=()), r"tune\.space\.D: empty list"),
        (replace(SPACE, b=(1, 2, 3)), r"tune\.space\.b: expected \[low, high\]"),
        (replace(SPACE, lr=(1e-2, 1e-3)), r"tune\.space\.lr: expected \[low, high\] with low <= high"),
        (replace(SPACE, alpha=(4, 6)), r"tune\.space\.alpha: no kernel fits: the DVL branch has 3 patches"),
        (replace(SPACE, D=(12,), h=(5, 7)), r"tune\.space\.h: no choice in \[5, 7\] divides model\.D=12"),
    ],
)
def test_bad_space_fails_naming_the_key(space, message):
    with pytest.raises(ConfigError, match=message):
        check_space(space, BASE, WINDOW, 3)


def test_unknown_fold_bad_counts_and_unreachable_storage_fail_naming_the_key(tmp_path):
    with pytest.raises(ConfigError, match=r"tune\.n_trials must be >= 1, got 0"):
        check_settings(TuneConfig(n_trials=0))
    folds = {f.name: f for f in make_folds(MISSIONS, MISSIONS, 1)}
    with pytest.raises(ConfigError, match=r"tune\.fold: Trajectory9 is not a fold \(have: Trajectory1, "):
        pick_fold(folds, "Trajectory9")
    with pytest.raises(ConfigError, match=r"tune\.storage: folder .*nowhere does not exist"):
        open_storage(str(tmp_path / "nowhere" / "study.log"), tmp_path / "study.db", 1)
    with pytest.raises(ConfigError, match=r"tune\.storage: cannot open postgresql://\*\*\*@127\.0\.0\.1:9/x") as err:
        open_storage("postgresql://me:secret@127.0.0.1:9/x", tmp_path / "study.db", 1)
    assert "secret" not in str(err.value)


def test_storage_syntax(tmp_path):
    default = open_storage(None, tmp_path / "tuning" / "study.db", 1)
    assert isinstance(default.optuna, optuna.storages.RDBStorage) and (tmp_path / "tuning" / "study.db").exists()
    journal = open_storage(str(tmp_path / "study.log"), tmp_path / "tuning" / "study.db", 1)
    assert isinstance(journal.optuna, optuna.storages.JournalStorage)
    assert optuna.storages._heartbeat.is_heartbeat_enabled(journal.optuna)  # a killed trial is retried there too
    url = open_storage(f"sqlite:///{tmp_path / 'other.db'}", tmp_path / "tuning" / "study.db", 1)
    assert url.url == f"sqlite:///{tmp_path / 'other.db'}" and (tmp_path / "other.db").exists()


def test_study_name_changes_with_what_decides_a_trial_only():
    objective, _ = make_objective(make_samples())
    tune = TuneConfig(space=SPACE)
    name = study_name(tune, objective)
    assert name.startswith("st-beamsnet-Trajectory1-")
    assert study_name(replace(tune, n_trials=200, worker=True, heartbeat_s=3), objective) == name
    assert study_name(tune, replace(objective, model=replace(BASE, D=64))) == name  # D is searched
    assert study_name(tune, replace(objective, model=replace(BASE, gamma=2))) != name
    assert study_name(replace(tune, max_epochs=9), objective) != name
    assert study_name(replace(tune, space=replace(SPACE, k=(1, 3))), objective) != name
    other = make_samples()
    other["target"] = other["target"] + 0.01
    assert study_name(tune, make_objective(other)[0]) != name


def test_every_training_setting_that_decides_a_trial_is_in_the_study_name():
    objective, _ = make_objective(make_samples())
    tune = TuneConfig(space=replace(SPACE, lr=None))
    name = study_name(tune, objective)
    # Which fold, seeds, exports, threads and jobs side by side a process runs, whether it resumes, and the epochs
    # (tune.max_epochs sets those) decide no trial.
    free = {"fold", "seeds", "seed", "export", "setup", "threads", "jobs", "resume", "max_epochs"}
    other = {"target": "velocity", "optimizer": "adam", "schedule": "cosine"}
    for f in fields(TrainConfig):
        if f.name in free:
            continue
        v = getattr(objective.train_cfg, f.name)
        if f.name in other:
            changed = other[f.name]
        else:
            changed = (not v) if isinstance(v, bool) else v * 0.5 if isinstance(v, float) else v + 1
        moved = replace(objective, train_cfg=replace(objective.train_cfg, **{f.name: changed}))
        assert study_name(tune, moved) != name, f.name


# --- trials --------------------------------------------------------------------------------------------


def test_bad_trials_are_pruned_and_recorded_and_more_trials_continue_the_study(study_dir):
    objective, _ = make_objective(make_samples())
    space = replace(SPACE, lr=(1e-7, 1e-2))
    tune = TuneConfig(
        n_trials=2, max_epochs=5, space=space, prune_startup_trials=1, prune_warmup_epochs=0, heartbeat_s=1
    )
    store, study, track = open_all(study_dir, tune, objective)
    fixed = {"alpha": 1, "beta": 1, "D": 8, "h": 2, "ffe": 8, "b": 1, "k": 1}
    study.enqueue_trial({**fixed, "lr": 1e-2})
    study.enqueue_trial({**fixed, "lr": 1e-7})  # learns nothing: worse than trial 0 after one epoch
    assert run_trials(study, objective, tune, track) == 2
    first, second = study.trials
    assert first.state == TrialState.COMPLETE and sorted(first.intermediate_values) == [0, 1, 2, 3, 4]
    assert first.value == min(first.intermediate_values.values())
    steps = sorted(second.intermediate_values)  # stopped before its last epoch
    assert second.state == TrialState.PRUNED and steps == list(range(len(steps))) and len(steps) < 5
    assert second.intermediate_values[steps[-1]] > first.intermediate_values[steps[-1]]
    runs = children(study_dir)
    assert runs[0] == {"state": "complete", "status": "FINISHED", "steps": [0, 1, 2, 3, 4]}
    assert runs[1] == {"state": "pruned", "status": "FINISHED", "steps": steps}
    table = trials_table(study)
    assert list(table["state"]) == ["COMPLETE", "PRUNED"] and list(table["lr"]) == [1e-2, 1e-7]
    assert table["value"][0] == pytest.approx(first.value)

    with pytest.raises(ValueError, match="at least 2 complete trials, the study has 1"):
        importances(study, space, BASE, WINDOW, 3, seed=0)
    figure = plots.importance_figure("no importance: one complete trial", 1, study_dir / "importance.png")
    assert figure.read_bytes()[:4] == b"\x89PNG"

    # Raising n_trials continues the same study: exactly one more trial, the first two untouched.
    more = replace(tune, n_trials=3)
    assert run_trials(study, objective, more, track) == 1
    assert [t.value for t in study.trials[:2]] == [first.value, second.value]
    assert counted(study) == 3 and len(study.trials) == 3


def test_a_retry_queued_after_the_last_place_was_taken_still_runs(study_dir):
    objective, _ = make_objective(make_samples(), max_epochs=1)
    tune = TuneConfig(n_trials=1, max_epochs=1, space=SPACE, **NO_PRUNING)
    _, study, track = open_all(study_dir, tune, objective)
    assert run_trials(study, objective, tune, track) == 1
    # What a process's stale-trial check leaves when another process took the last place meanwhile.
    study.enqueue_trial(study.trials[0].params)
    assert run_trials(study, objective, tune, track) == 1
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2


def test_a_trial_failed_by_another_process_as_it_ended_gives_way_to_its_retry(study_dir, monkeypatch):
    objective, _ = make_objective(make_samples(), max_epochs=1)
    tune = TuneConfig(n_trials=1, max_epochs=1, space=SPACE, **NO_PRUNING)
    _, study, track = open_all(study_dir, tune, objective)
    real_fit = tuning_trials.fit

    def fit_then_failed_elsewhere(*args, **kwargs):  # real training; then another process's stale check
        out = real_fit(*args, **kwargs)
        if len(study.trials) == 1:
            (running,) = study.get_trials(states=(TrialState.RUNNING,))
            study._storage.set_trial_state_values(running._trial_id, TrialState.FAIL)
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                RetryHeartbeatStaleTrialCallback()(study, study._storage.get_trial(running._trial_id))
        return out

    monkeypatch.setattr(tuning_trials, "fit", fit_then_failed_elsewhere)
    assert run_trials(study, objective, tune, track) == 1  # Optuna's own "Should not reach." no longer stops it
    first, retry = study.trials
    assert [first.state, retry.state] == [TrialState.FAIL, TrialState.COMPLETE] and retry.params == first.params
    runs = children(study_dir)
    assert (runs[0]["state"], runs[0]["status"]) == ("failed", "FAILED")  # it had ended its run as complete
    assert (runs[1]["state"], runs[1]["status"]) == ("complete", "FINISHED")


def test_the_study_never_reads_the_test_mission(study_dir):
    # Every array of the test mission is NaN: any of it in training or validation makes the loss NaN.
    samples = make_samples(poison="Trajectory1")
    objective, test = make_objective(samples)
    assert np.isnan(test["imu"]).all() and not np.isnan(objective.train["imu"]).any()
    tune = TuneConfig(n_trials=2, max_epochs=1, space=SPACE, **NO_PRUNING)
    _, study, _ = open_all(study_dir, tune, objective)
    run_trials(study, objective, tune, None)
    assert [t.state for t in study.trials] == [TrialState.COMPLETE] * 2
    assert all(math.isfinite(t.value) for t in study.trials)


def test_a_killed_study_resumes_keeps_completed_trials_and_retries_the_running_one(study_dir):
    objective, _ = make_objective(make_samples(), max_epochs=20)
    tune = TuneConfig(n_trials=3, max_epochs=20, space=SPACE, **NO_PRUNING)
    worker = start_worker(study_dir, n_trials=3, max_epochs=20, wait=True)
    _, study, track = open_all(study_dir, tune, objective)
    deadline = time.monotonic() + 90
    while True:  # kill the worker in the middle of its second trial
        assert worker.is_alive() and time.monotonic() < deadline, output(worker)
        trials = study.get_trials()
        running = [t for t in trials if t.state == TrialState.RUNNING and len(t.intermediate_values) >= 2]
        if running and running[0].number >= 1:
            break
        time.sleep(0.05)
    os.kill(worker.pid, signal.SIGKILL)
    worker.join()
    before = {t.number: t for t in study.get_trials()}
    killed = running[0].number
    assert before[killed].state == TrialState.RUNNING and before[0].state == TrialState.COMPLETE

    run_trials(study, objective, tune, track)  # retries the killed trial once its heartbeat is 2 s old
    trials = study.get_trials()
    assert counted(study) == 3 and len(trials) == 4
    assert trials[killed].state == TrialState.FAIL
    retry = [t for t in trials if t.system_attrs.get("failed_trial") == killed]
    assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE and retry[0].params == before[killed].params
    assert all(trials[n].value == before[n].value for n in before if before[n].state == TrialState.COMPLETE)
    assert trial_counts(study) == {
        "run": 4,
        "complete": 3,
        "pruned": 0,
        "failed": 1,
        "retried": 1,
        "running": 0,
        "waiting": 0,
    }
    sync_tracking(study, track)
    runs = children(study_dir)
    assert sorted(runs) == [0, 1, 2, 3]
    assert runs[killed]["state"] == "failed" and runs[killed]["status"] == "FAILED"
    assert runs[retry[0].number]["steps"] == list(range(20))
    table = trials_table(study)
    assert table["note"][killed] == f"its heartbeat stopped; retried as trial {retry[0].number}"


@pytest.fixture(params=["sqlite", "journal", "postgresql"])
def new_storage(request, study_dir):
    """Return a study storage that does not exist yet: an SQLite file, a journal file, an empty database."""
    if request.param == "postgresql":
        return request.getfixturevalue("postgres_url")
    return str(study_dir / ("study.log" if request.param == "journal" else "shared.db"))


@pytest.mark.serial  # three workers racing for one storage: timed and load-sensitive, so alone on the machine
def test_three_workers_started_at_once_on_a_new_storage_survive_one_killed_inside_a_trial(study_dir, new_storage):
    n_trials, workers = 5, 3
    barrier = str(study_dir / "go")
    # A 3 s heartbeat: three trainings on two cores can starve a beat for 2 s (a late beat costs a retry).
    procs = [
        start_worker(
            study_dir, n_trials=n_trials, max_epochs=12, wait=True, storage=new_storage, barrier=barrier, heartbeat_s=3
        )
        for _ in range(workers)
    ]
    deadline = time.monotonic() + 120
    while len(list(study_dir.glob("go.ready*"))) < workers:  # every worker imported, none opened the storage
        assert time.monotonic() < deadline and all(p.is_alive() for p in procs), [output(p) for p in procs]
        time.sleep(0.05)
    Path(barrier).touch()
    store = open_storage(new_storage, study_dir / "study.db", 1)
    while True:  # kill a worker in the middle of a trial (its second epoch or later)
        assert time.monotonic() < deadline, [output(p)[-2000:] for p in procs if not p.is_alive()]
        names = optuna.get_all_study_names(store.optuna)
        trials = optuna.load_study(study_name=names[0], storage=store.optuna).get_trials() if names else []
        running = [t for t in trials if t.state == TrialState.RUNNING and len(t.intermediate_values) >= 2]
        if running:
            break
        time.sleep(0.05)
    killed = running[0]
    victim = next(p for p in procs if killed.user_attrs["process"].endswith(f":{p.pid}"))
    os.kill(victim.pid, signal.SIGKILL)
    victim.join()
    study = optuna.load_study(study_name=names[0], storage=store.optuna)
    before = {t.number: t for t in study.get_trials() if t.state.is_finished()}
    for p in procs:
        if p is not victim:
            p.join(240)
            assert p.exitcode == 0, output(p)[-3000:]

    trials = study.get_trials()
    states = [t.state for t in trials]
    print(f"\n{new_storage.split('/')[-1]}: {trial_counts(study)}, states {[(t.number, t.state.name) for t in trials]}")
    assert n_trials <= counted(study) <= n_trials + workers - 1
    assert trials[killed.number].state == TrialState.FAIL
    assert not {TrialState.RUNNING, TrialState.WAITING} & set(states)
    for failed in (t for t in trials if t.state == TrialState.FAIL):  # the killed one, and any with a late beat
        retry = [t for t in trials if t.system_attrs.get("failed_trial") == failed.number]
        assert len(retry) == 1 and retry[0].state in COUNTED and retry[0].params == failed.params
    assert all(trials[n].state == t.state and trials[n].value == t.value for n, t in before.items())
    assert len({t.user_attrs["process"] for t in trials}) == workers, "every worker ran trials"
    assert sorted(children(study_dir)) == [t.number for t in trials]  # one MLflow run per trial: none ran twice


def stop_between_writes(worker, storage: str, kind: str, deadline: float) -> None:
    """SIGSTOP the worker, again until it holds no lock of the storage: a process stopped inside a SQLite read or
    write blocks every other process's commit (SQLite's rule), and one stopped holding the journal's lock file
    would have it broken under it (the takeover of a dead process's lock); neither is what this test is about."""
    while True:
        os.kill(worker.pid, signal.SIGSTOP)
        if not storage_locked(storage, kind):
            return
        assert time.monotonic() < deadline, "the worker held the storage's lock at every stop"
        os.kill(worker.pid, signal.SIGCONT)
        time.sleep(0.05)


def storage_locked(storage: str, kind: str) -> bool:
    """Return True while some process holds the SQLite database's lock or the journal file's lock."""
    if kind == "journal":
        return os.path.lexists(storage + ".lock")  # JournalFileSymlinkLock: the link exists while it is held
    try:
        db = sqlite3.connect(storage, timeout=0.2, isolation_level=None)
        try:
            db.execute("BEGIN EXCLUSIVE")  # no other reader nor writer: a commit would go through
            db.execute("ROLLBACK")
        finally:
            db.close()
        return False
    except sqlite3.OperationalError:
        return True


@pytest.mark.parametrize("kind", ["sqlite", "journal"])
def test_a_stalled_worker_whose_trial_another_process_failed_goes_on_and_the_retry_takes_its_place(study_dir, kind):
    storage = str(study_dir / ("study.log" if kind == "journal" else "study.db"))
    objective, _ = make_objective(make_samples(), max_epochs=20)
    tune = TuneConfig(n_trials=1, max_epochs=20, space=SPACE, **NO_PRUNING)
    worker = start_worker(study_dir, n_trials=1, max_epochs=20, wait=True, storage=storage)
    store, study, _ = open_all(study_dir, tune, objective, storage)
    deadline = time.monotonic() + 90
    while True:  # stall the worker inside its first trial, as an overloaded machine would
        assert worker.is_alive() and time.monotonic() < deadline, output(worker)
        running = [t for t in study.get_trials() if t.state == TrialState.RUNNING and t.intermediate_values]
        if running:
            break
        time.sleep(0.05)
    stop_between_writes(worker, storage, kind, deadline)
    time.sleep(3.5)  # past the 2 s grace of a 1 s heartbeat, in SQLite's whole seconds too
    optuna.storages.fail_stale_trials(study)  # what any other process of the study does before each trial
    stalled = study.get_trials()[running[0].number]
    assert stalled.state == TrialState.FAIL and [t.state for t in study.get_trials()][-1] == TrialState.WAITING
    os.kill(worker.pid, signal.SIGCONT)
    worker.join(120)
    out = output(worker)
    assert worker.exitcode == 0, out[-3000:]
    assert f"tune: trial {stalled.number} was failed by another process" in out
    assert "Traceback" not in out, out[-3000:]  # neither the heartbeat thread nor the trial
    trials = study.get_trials()
    assert counted(study) == 1 and [t.state for t in trials].count(TrialState.FAIL) == 1
    retry = [t for t in trials if t.system_attrs.get("failed_trial") == stalled.number]
    assert len(retry) == 1 and retry[0].state == TrialState.COMPLETE and retry[0].params == stalled.params
    runs = children(study_dir)
    assert sorted(runs) == [t.number for t in trials]
    assert runs[stalled.number]["status"] == "FAILED" and runs[retry[0].number]["state"] == "complete"


# --- the stage -------------------------------------------------------------------------------------


def test_stage_writes_its_outputs_scores_once_and_leaves_conf_alone(study_dir):
    samples = make_samples()
    # Poison what the held-out scoring never reads: the test mission's epochs that are not outages.
    rows = (samples["mission"] == "Trajectory1") & ~samples["is_outage"]
    for name in ("imu", "dvl_past", "target"):
        samples[name][rows] = np.nan
    (study_dir / "dataset").mkdir()
    save_dataset(samples, study_dir / "dataset")
    make_split(study_dir / "dataset", study_dir / "split", MISSIONS, 1, train_on="all")
    test = fold_samples(samples, make_folds(MISSIONS, ["Trajectory1"], 1)[0], "all")[2]
    # The train stage's metrics of the configured model (seed 42, tiny's first) over tiny's two noise draws.
    drawn = noise_draws(test, NoiseConfig(), 2, 42)
    ma = [BASELINES["ma"]({"imu": t["imu"], "dvl_past": t["dvl_past"]}) for t in drawn]
    configured = table_metrics(
        pd.concat(
            [predictions_table(t, {"st_beamsnet": m * 1.01, "ma": m}) for t, m in zip(drawn, ma)], ignore_index=True
        )
    )
    write_json(study_dir / "fold_metrics" / "Trajectory1" / "seed42.json", configured)
    conf_before = {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in (ROOT / "conf").rglob("*.yaml")}
    paths = {
        "dataset": "dataset",
        "split": "split",
        "fold_metrics": "fold_metrics",
        "tuning": "tuning",
        "figures": "figures",
        "models": "models",
    }
    overrides = [f"paths.{k}={study_dir / v}" for k, v in paths.items()] + [
        "profile=tiny",
        f"mlflow.tracking_uri=sqlite:///{study_dir / 'mlflow.db'}",
        f"hydra.run.dir={study_dir / 'hydra'}",
        "train.threads=1",
        f"ingest.window={WINDOW}",
    ]
    done = subprocess.run([sys.executable, "-m", "pipeline.tune", *overrides], cwd=ROOT, capture_output=True, text=True)
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]

    summary = json.loads((study_dir / "tuning" / "summary.json").read_text())
    table = pd.read_csv(study_dir / "tuning" / "trials.csv")
    best = yaml.safe_load((study_dir / "tuning" / "best_params.yaml").read_text())
    assert summary["trials"]["complete"] + summary["trials"]["pruned"] == 3 == len(table)
    assert table["value"].notna().all() and np.isfinite(table["value"]).all()
    winner = table[table["state"] == "COMPLETE"].sort_values("value").iloc[0]
    assert best["trial"] == summary["best"]["trial"] == winner["number"]
    searched = {k: int(winner[k]) for k in ("alpha", "beta", "D", "h", "ffe", "b", "k")}
    fixed = {k: getattr(ModelConfig(), k) for k in ("gamma", "dvl_gamma", "integrals", "rotation", "levelled")}
    assert best["model"] == {**searched, **fixed}  # the rest: conf's and tiny's model.*
    assert best["train"]["lr"] == pytest.approx(winner["lr"])
    assert summary["heldout"]["ma"] == configured["ma"]
    assert summary["heldout"]["configured"] == configured["st_beamsnet"]
    assert math.isfinite(summary["heldout"]["tuned"]["rmse"])
    assert (study_dir / "tuning" / "model" / "best.ckpt").exists() and (study_dir / "tuning" / "study.db").exists()
    for figure in ("tuning_history.png", "tuning_importance.png"):
        assert (study_dir / "figures" / figure).read_bytes()[:4] == b"\x89PNG"
    assert len(children(study_dir)) == 3
    assert {p: hashlib.sha256(p.read_bytes()).hexdigest() for p in (ROOT / "conf").rglob("*.yaml")} == conf_before

    # A bad key ends the stage at once with one line naming it, before any trial.
    bad = subprocess.run(
        [sys.executable, "-m", "pipeline.tune", *overrides, "tune.fold=Trajectory9"],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2
    assert bad.stderr.strip().splitlines()[-1].startswith("error: tune.fold: Trajectory9 is not a fold")
