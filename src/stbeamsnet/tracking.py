"""MLflow: by default one SQLite store `mlflow.db` at the repository root, artifacts in `mlartifacts/`
beside it; `mlflow.tracking_uri=http://HOST:PORT` logs to a tracking server instead (`make server`).

Every pipeline execution gets a parent run; each fold x seed training is a child run inside it. They
run as separate DVC stages (separate processes), so a parent is found again by a key: the hash of the
configuration (all but the fold, seed and setup) and the git commit. An entry (fold/method/seed) that
already has a finished child in the newest parent with that key starts a new parent: a new execution.

A child run carries MLflow's standard source tags (`mlflow.source.*`, with the git commit) and its
dataset as a run input whose digest is the DVC hash of the dataset folder. Its model (model/serving.py)
is registered under one name per experiment; `set_best_alias` points the alias at the best version.
"""

from __future__ import annotations

import contextlib
import fcntl
import functools
import hashlib
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from stbeamsnet.config import repo_root
from stbeamsnet.errors import ConfigError

PARENT_KEY = "stbeamsnet.parent_key"
ROLE = "stbeamsnet.role"
ENTRY = "stbeamsnet.entry"  # a child's fold/method/seed
PROCESS = "stbeamsnet.process"  # host:pid of the process that ran a child run
BEST = "best"  # the alias of the registered model's best version (set_best_alias)


def tracking_uri(uri: str | None = None) -> str:
    """Return the tracking URI: `uri` as given, else the absolute SQLite store at the repository root."""
    return uri or f"sqlite:///{repo_root() / 'mlflow.db'}"


def check_reachable(uri: str) -> None:
    """Raise ConfigError naming mlflow.tracking_uri when the store cannot be opened within seconds."""
    import mlflow

    if uri.startswith("sqlite:///"):
        folder = Path(uri[len("sqlite:///") :]).parent
        if not folder.is_dir():
            raise ConfigError(f"mlflow.tracking_uri: folder {folder} does not exist")
        return
    if uri.startswith(("http://", "https://")):
        import urllib.request

        try:
            urllib.request.urlopen(uri.rstrip("/") + "/health", timeout=3)
        except Exception as err:  # noqa: BLE001 - any failure means unreachable
            raise ConfigError(f"mlflow.tracking_uri: {uri} is unreachable ({err})") from None
        return
    try:  # a database URL: connecting is the check
        mlflow.tracking.MlflowClient(tracking_uri=uri).search_experiments(max_results=1)
    except Exception as err:  # noqa: BLE001 - any failure means unreachable
        raise ConfigError(f"mlflow.tracking_uri: {uri} cannot be opened ({str(err).splitlines()[0]})") from None


def _git(*args: str) -> str:
    return subprocess.run(["git", *args], capture_output=True, text=True, check=True, cwd=repo_root()).stdout.strip()


def git_commit() -> str:
    """Return the current git commit, with '+dirty' when the work tree has changes, or 'unknown'."""
    try:
        return _git("rev-parse", "HEAD") + ("+dirty" if _git("status", "--porcelain", "--untracked-files=no") else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def source_tags() -> dict[str, str]:
    """Return MLflow's standard source tags of this process: entry point, type, user and git commit, branch,
    remote, dirty (what fills the UI's Source column)."""
    from mlflow.tracking.context.registry import resolve_tags
    from mlflow.utils import mlflow_tags as t

    tags = {k: v for k, v in resolve_tags().items() if k.startswith("mlflow.source.") or k == t.MLFLOW_USER}
    entry = Path(sys.argv[0]).resolve()
    if entry.is_relative_to(repo_root()):  # pipeline/train.py, not the full path of this checkout
        tags[t.MLFLOW_SOURCE_NAME] = str(entry.relative_to(repo_root()))
    commit = git_commit()
    if commit != "unknown":
        tags[t.MLFLOW_GIT_COMMIT], dirty = commit.split("+")[0], commit.endswith("+dirty")
        tags[t.MLFLOW_GIT_DIRTY] = str(dirty).lower()
        for key, args in (
            (t.MLFLOW_GIT_BRANCH, ("branch", "--show-current")),
            (t.MLFLOW_GIT_REPO_URL, ("remote", "get-url", "origin")),
        ):
            with contextlib.suppress(OSError, subprocess.CalledProcessError):
                if value := _git(*args):
                    tags[key] = value
    return tags


def dataset_digest(folder: Path) -> tuple[str, str]:
    """Return (digest, where from) of a dataset folder: DVC's hash of it in dvc.lock when the files match it,
    else the md5 of its samples.npz (a folder DVC does not track, or one changed since `dvc repro`)."""
    import yaml

    folder = Path(folder).resolve()
    samples = folder / "samples.npz"
    md5 = hashlib.md5(samples.read_bytes()).hexdigest()
    lock = repo_root() / "dvc.lock"
    if lock.exists() and folder.is_relative_to(repo_root()):
        path = str(folder.relative_to(repo_root()))
        # libyaml's loader where PyYAML has it: the lock of every train entry took 0.9 s in pure Python, 0.14 s so.
        loader = getattr(yaml, "CSafeLoader", yaml.SafeLoader)
        stages = (yaml.load(lock.read_text(), Loader=loader) or {}).get("stages", {})
        for out in (o for stage in stages.values() for o in stage.get("outs", [])):
            if out.get("path") == path and str(out.get("md5", "")).endswith(".dir"):
                # The .dir manifest in DVC's cache lists each file's md5: the lock's hash is this folder's if
                # samples.npz is the one it lists.
                h = out["md5"]
                manifest = repo_root() / ".dvc" / "cache" / "files" / "md5" / h[:2] / h[2:]
                if manifest.exists():
                    entries = {e["relpath"]: e["md5"] for e in json.loads(manifest.read_text())}
                    if entries.get("samples.npz") == md5:
                        return h, "dvc.lock"
    return md5, "md5 of samples.npz"


def log_dataset(mlflow_client, run_id: str, folder: Path, context: str = "training") -> None:
    """Log the dataset folder as the run's input (the UI's Dataset column), its digest from `dataset_digest`."""
    from mlflow.entities import Dataset, DatasetInput, InputTag
    from mlflow.utils.mlflow_tags import MLFLOW_DATASET_CONTEXT

    digest, origin = dataset_digest(folder)
    dataset = Dataset(
        name=Path(folder).name,
        digest=digest,
        source_type="local",
        source=json.dumps({"uri": Path(folder).resolve().as_uri()}),
        profile=json.dumps({"digest": origin}),
    )
    inputs = [DatasetInput(dataset, tags=[InputTag(MLFLOW_DATASET_CONTEXT, context)])]
    # Two workers logging the same dataset at once collide on its key (PostgreSQL: UniqueViolation on dataset_pk).
    again_on_key_race(lambda: mlflow_client.log_inputs(run_id, datasets=inputs), "dataset_pk", "UNIQUE constraint")


def again_on_key_race(call, *keys: str):
    """Return call(), called once more when it fails on a unique key whose error names one of `keys`: the store
    gets or creates a row in two steps, so two processes creating the same row at once collide, and the second
    try finds the row the other wrote."""
    try:
        return call()
    except Exception as err:
        if not any(key in str(err) for key in keys):
            raise
        return call()


def register(uri: str, model_uri: str, name: str, tags: dict):
    """Return the new ModelVersion of `model_uri` under the registered model `name` of the store `uri` (the
    registered model created if missing)."""
    import mlflow

    mlflow.set_tracking_uri(uri)
    return mlflow.register_model(model_uri, name, tags={k: str(v) for k, v in tags.items()})


def set_best_alias(mlflow_client, name: str, match: dict[str, str], score: str, alias: str = BEST) -> str | None:
    """Point `alias` of registered model `name` at the version with the lowest tag `score` among those whose
    tags equal `match`, the newest version of each fold and seed alone; return that version (None if none).

    Every entry calls it after registering its own version, so whichever finishes last sees them all.
    """
    # Two processes pointing it at once collide on its key (SQLite: UNIQUE on registered_model_aliases); the second
    # try, its versions searched again, updates the row.
    point = functools.partial(_point_best_alias, mlflow_client, name, match, score, alias)
    return again_on_key_race(point, "registered_model_aliases", "UniqueViolation")


def _point_best_alias(mlflow_client, name: str, match: dict[str, str], score: str, alias: str) -> str | None:
    latest = {}
    for v in mlflow_client.search_model_versions(f"name = '{name}'"):
        if all(v.tags.get(k) == str(want) for k, want in match.items()) and score in v.tags:
            key = (v.tags.get("fold"), v.tags.get("seed"))
            if key not in latest or int(v.version) > int(latest[key].version):
                latest[key] = v
    if not latest:
        return None
    best = min(latest.values(), key=lambda v: (float(v.tags[score]), int(v.version)))
    mlflow_client.set_registered_model_alias(name, alias, best.version)
    return str(best.version)


def flatten(params: dict, prefix: str = "") -> dict[str, str]:
    """Return nested params as {"a.b": "value"} strings, as MLflow stores them."""
    flat = {}
    for key, value in params.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = json.dumps(value) if isinstance(value, (list, tuple)) else str(value)
    return flat


@contextlib.contextmanager
def store_lock(uri: str):
    """Hold a lock of this machine's processes on the tracking store during the block: beside an SQLite store,
    whose tables the first process to open it creates (MLflow does not guard against two doing so at once), and
    for any store while a run's workers look up or create the parent run of their one execution."""
    if uri.startswith("sqlite:///"):
        path = Path(f"{uri[len('sqlite:///') :]}.lock")
    else:  # a server: the workers side by side are on this machine
        path = Path(tempfile.gettempdir()) / f"stbeamsnet-mlflow-{hashlib.sha256(uri.encode()).hexdigest()[:16]}.lock"
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)  # released by the kernel if the process dies
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def client(uri: str | None = None):
    """Return an MlflowClient on the tracking store, its tables created if missing."""
    from mlflow.tracking import MlflowClient

    uri = tracking_uri(uri)
    with store_lock(uri):
        mlflow_client = MlflowClient(tracking_uri=uri)
        mlflow_client.search_experiments(max_results=1)
    return mlflow_client


def experiment_id(mlflow_client, name: str) -> str:
    """Return the id of experiment `name`, created if missing (artifacts beside a local store; a server's
    own artifact root otherwise)."""
    from mlflow.exceptions import MlflowException

    found = mlflow_client.get_experiment_by_name(name)
    if found is not None:
        return found.experiment_id
    local = not mlflow_client.tracking_uri.startswith(("http://", "https://"))
    artifacts = (repo_root() / "mlartifacts" / name).as_uri() if local else None
    try:
        return mlflow_client.create_experiment(name, artifact_location=artifacts)
    except MlflowException:  # another process created it since
        found = mlflow_client.get_experiment_by_name(name)
        if found is None:
            raise
        return found.experiment_id


def parent_key(params: dict) -> str:
    """Return the key that groups the folds, seeds and setups of one pipeline execution."""
    rest = {k: v for k, v in params.items() if k != "train"}
    rest["train"] = {k: v for k, v in params.get("train", {}).items() if k not in ("fold", "seeds", "seed", "setup")}
    # The commit without '+dirty': files edited while the folds run must not split the execution.
    text = json.dumps(rest, sort_keys=True) + git_commit().split("+")[0]
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def parent_run(mlflow_client, exp_id: str, params: dict, entry: str | None, name: str) -> str:
    """Return the id of the parent run for this execution, creating it when needed.

    `entry` names the child about to start (fold/method/seed): a parent that already finished one of that
    name belongs to an earlier execution.
    """
    key = parent_key(params)
    found = mlflow_client.search_runs(
        [exp_id], filter_string=f"tags.`{PARENT_KEY}` = '{key}'", order_by=["attributes.start_time DESC"], max_results=1
    )
    if found:
        run_id = found[0].info.run_id
        if entry is None:
            return run_id
        earlier = mlflow_client.search_runs(
            [exp_id], filter_string=f"tags.`mlflow.parentRunId` = '{run_id}' and tags.`{ENTRY}` = '{entry}'"
        )
        if not any(r.info.status == "FINISHED" for r in earlier):
            for r in earlier:  # an entry that was killed: its run ends as KILLED, the retry joins the same parent
                mlflow_client.set_terminated(r.info.run_id, status="KILLED")
            return run_id
    run = mlflow_client.create_run(exp_id, run_name=name, tags={PARENT_KEY: key, ROLE: "parent"})
    log_params(mlflow_client, run.info.run_id, {**params, "git_commit": git_commit()})
    return run.info.run_id


def pipeline_parent(uri: str | None, experiment: str, params: dict, name: str):
    """Return (client, experiment id, parent run id) of this pipeline execution, the run created if needed."""
    mlflow_client = client(uri)
    exp_id = experiment_id(mlflow_client, experiment)
    return mlflow_client, exp_id, parent_run(mlflow_client, exp_id, params, None, name)


def child_run(mlflow_client, exp_id: str, parent_id: str, name: str, params: dict, tags: dict | None = None) -> str:
    """Return the id of a new run nested in `parent_id` with `params` logged."""
    process = f"{socket.gethostname()}:{os.getpid()}"
    run = mlflow_client.create_run(
        exp_id, run_name=name, tags={"mlflow.parentRunId": parent_id, ROLE: "child", PROCESS: process, **(tags or {})}
    )
    log_params(mlflow_client, run.info.run_id, params)
    return run.info.run_id


def log_params(mlflow_client, run_id: str, params: dict) -> None:
    """Log nested params as flat `a.b` names, in batches of MLflow's limit (100), values cut to its 6000 chars."""
    from mlflow.entities import Param

    flat = [Param(k, v[:6000]) for k, v in flatten(params).items()]
    for i in range(0, len(flat), 100):
        mlflow_client.log_batch(run_id, params=flat[i : i + 100])


def log_metrics(mlflow_client, run_id: str, metrics: dict, prefix: str = "") -> None:
    """Log nested numeric metrics as flat `prefix.a.b` names."""
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    flat = {k: float(v) for k, v in flatten(metrics, prefix).items()}
    mlflow_client.log_batch(run_id, metrics=[Metric(k.replace("/", "_"), v, now, 0) for k, v in flat.items()])


def log_curves(mlflow_client, run_id: str, curves: dict, prefix: str = "") -> None:
    """Log horizon curves as `prefix<method>.<metric>`, one value per outage step (MLflow's step)."""
    from mlflow.entities import Metric

    now = int(time.time() * 1000)
    metrics = [
        Metric(f"{prefix}{method}.{name}", float(v), now, step)
        for method, values in curves["methods"].items()
        for name, series in values.items()
        for step, v in zip(curves["steps"], series)
    ]
    for i in range(0, len(metrics), 1000):  # MLflow's batch limit
        mlflow_client.log_batch(run_id, metrics=metrics[i : i + 1000])
