"""A tracked train entry's MLflow model: model.onnx, the registered version and its alias, the run's dataset and
source, and `mlflow models serve` answering an HTTP request on 127.0.0.1 with the module's forecast."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import urllib.error
import urllib.request
from pathlib import Path

import mlflow
import numpy as np
import pytest
import torch
from mlflow.tracking import MlflowClient

from servers import wait_until_up
from stbeamsnet import tracking
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows, mission_seed
from stbeamsnet.data.samples import concat, save
from stbeamsnet.data.split import fit_stats, fold_samples, make_folds
from stbeamsnet.evaluation.folds import FoldOutputs, FoldRun, Tracking, run_fold
from stbeamsnet.evaluation.kalman import measurement_variance
from stbeamsnet.model.export import load_exported
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.runtime import OnnxForecast
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.model.training import forecast, load_module
from tables import mission_table
from tiny_project import ROOT, free_port

MISSIONS, WINDOW, NAME = ["M1", "M2", "M3"], 10, "st-beamsnet-test"


@pytest.fixture(scope="module")
def entry(tmp_path_factory):
    """One tracked tiny train entry (fold M1, seed 1) in an SQLite store: (folder, store URI, test samples)."""
    folder = tmp_path_factory.mktemp("serving")
    torch.set_num_threads(1)
    parts = [
        build_windows(mission_table(48, window=WINDOW, seed=i, offset=0.1 * i), m, DatasetConfig(), OutageConfig(),
                      mission_seed(42, m), window=WINDOW)
        for i, m in enumerate(MISSIONS)
    ]  # fmt: skip
    samples = concat(parts)
    (folder / "dataset").mkdir()
    save(samples, folder / "dataset" / "samples.npz")
    fold = make_folds(MISSIONS, ["M1"], 1)[0]
    train, _, test = fold_samples(samples, fold, "all", 2 * WINDOW)
    uri = f"sqlite:///{folder / 'mlflow.db'}"
    # Artifacts in the test's folder, not beside the repository's store.
    MlflowClient(uri).create_experiment(NAME, artifact_location=(folder / "artifacts").as_uri())
    track = Tracking(uri, NAME, "test", {"model": {"D": 8}, "train": {"fold": "M1"}}, dataset=folder / "dataset")
    run = FoldRun(
        fold=fold,
        seed=1,
        method="st_beamsnet",
        model=ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=True),
        train=TrainConfig(target="residual", batch_size=16, max_epochs=2, patience=5, threads=1),
        noise=NoiseConfig(),
        draws=1,
        draw_seed=42,
        imu_len=2 * WINDOW,
        window=WINDOW,
        prior_epochs=30.0,
    )
    outputs = FoldOutputs.under(folder, _Paths, "M1", 1)
    run_fold(samples, run, fit_stats(train["imu"], train["target"]), outputs, track, progress=False)
    return outputs, uri, test


class _Paths:
    models, forecasts, fold_metrics, horizon = "models", "forecasts", "fold_metrics", "horizon"


def expected(outputs: FoldOutputs, imu: np.ndarray, dvl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return model.ts's forecasts and flags, checked against the module's (the network) where the flag is 0."""
    ts, _ = load_exported(outputs.model_dir / "model.ts")
    with torch.no_grad():
        v, flag = (t.numpy() for t in ts.forecast_flagged(torch.from_numpy(imu), torch.from_numpy(dvl)))
    ok = flag == 0
    network = forecast(load_module(outputs.model_dir / "best.ckpt"), imu, dvl)
    np.testing.assert_allclose(v[ok], network[ok], rtol=0, atol=1e-5)
    return v, flag


def test_the_onnx_file_forecasts_the_folds_test_samples_as_the_module(entry):
    outputs, _, test = entry
    v, flag = OnnxForecast(outputs.model_dir / "model.onnx").forecast_flagged(test["imu"], test["dvl_past"])
    v_ts, flag_ts = expected(outputs, test["imu"], test["dvl_past"])
    # The tiny test mission lies partly outside the fit missions' DVL range: both files answer MA there.
    assert flag.tolist() == flag_ts.tolist() and 0 < (flag == 0).sum() < len(flag)
    np.testing.assert_allclose(v, v_ts, rtol=0, atol=1e-5)


def test_the_onnx_file_carries_the_missions_variance_ratio_of_the_validation_scores(entry):
    outputs, _, _ = entry
    scores = json.loads(outputs.validation.read_text())
    spread = OnnxForecast(outputs.model_dir / "model.onnx").meta["uncertainty"]
    assert spread["prior_epochs"] == scores["prior_epochs"] == 30.0
    assert spread["residual_variance"] == scores["residual_variance"]["st_beamsnet"]
    assert spread["ma_residual_variance"] == scores["residual_variance"]["ma"]
    assert "sqrt(rho)" in spread["meaning"]


def test_the_run_has_its_model_registered_its_dataset_and_its_source(entry):
    outputs, uri, _ = entry
    client = MlflowClient(uri)
    (version,) = client.search_model_versions(f"name = '{NAME}'")
    assert {k: version.tags[k] for k in ("fold", "seed", "method")} == {
        "fold": "M1",
        "seed": "1",
        "method": "st_beamsnet",
    }
    assert client.get_model_version_by_alias(NAME, tracking.BEST).version == version.version
    run = client.get_run(version.run_id)
    assert float(version.tags["val_rmse_mps"]) == pytest.approx(run.data.metrics["val.rmse_mps"])
    assert run.data.metrics["export.onnx_max_abs_diff_mps"] <= 1e-5
    (dataset,) = run.inputs.dataset_inputs
    md5 = hashlib.md5((outputs.model_dir.parents[2] / "dataset" / "samples.npz").read_bytes()).hexdigest()
    assert dataset.dataset.digest == md5  # no dvc.lock tracks the test's folder: the file's own md5
    assert dataset.tags[0].value == "training"
    head = subprocess.run(["git", "rev-parse", "HEAD"], capture_output=True, text=True, cwd=ROOT).stdout.strip()
    assert run.data.tags["mlflow.source.git.commit"] == head and run.data.tags["mlflow.source.type"] == "LOCAL"
    assert {"model.onnx", "model.ts", "best.ckpt"} <= {a.path for a in client.list_artifacts(run.info.run_id)}
    mlflow.set_tracking_uri(uri)
    info = mlflow.models.get_model_info(f"models:/{NAME}@{tracking.BEST}")
    assert info.signature.inputs.input_names() == ["imu", "dvl"]
    assert info.signature.outputs.input_names() == ["velocity", "std", "dof", "flag"]
    assert info.signature.inputs.inputs[0].shape == (-1, 2 * WINDOW, 9)  # acc, gyro, levelled acceleration


def test_the_best_alias_goes_to_the_lowest_validation_rmse_of_the_newest_version_per_entry(tmp_path):
    client = MlflowClient(f"sqlite:///{tmp_path / 'mlflow.db'}")
    client.create_registered_model("m")
    for fold, seed, score, key in [("A", 1, 0.3, "k"), ("A", 2, 0.2, "k"), ("B", 1, 0.1, "old"), ("A", 2, 0.4, "k")]:
        tags = {"fold": fold, "seed": seed, "method": "st_beamsnet", "val_rmse_mps": score, "key": key}
        client.create_model_version(
            "m", source=(tmp_path / "model").as_uri(), tags={k: str(v) for k, v in tags.items()}
        )
    # Versions 1 (A/1, 0.3), 2 (A/2, 0.2, replaced by 4, 0.4), 3 (another configuration).
    assert tracking.set_best_alias(client, "m", {"key": "k"}, "val_rmse_mps") == "1"
    assert str(client.get_model_version_by_alias("m", tracking.BEST).version) == "1"
    assert tracking.set_best_alias(client, "m", {"key": "none"}, "val_rmse_mps") is None


@pytest.fixture
def server(entry, tmp_path):
    """Yield the URL of `mlflow models serve -m models:/NAME@best --env-manager local` on a free port."""
    _, uri, _ = entry
    port = free_port()
    command = [str(Path(sys.executable).parent / "mlflow"), "models", "serve", "-m", f"models:/{NAME}@{tracking.BEST}"]
    command += ["--env-manager", "local", "--host", "127.0.0.1", "--port", str(port), "--workers", "1"]
    env = {
        **os.environ,
        "MLFLOW_TRACKING_URI": uri,
        "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")]),
        # The server execs uvicorn by name: the environment's, as with an activated .venv.
        "PATH": os.pathsep.join([str(Path(sys.executable).parent), os.environ.get("PATH", "")]),
    }
    log = open(tmp_path / "serve.log", "w")  # noqa: SIM115 - closed below
    proc = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)
    url = f"http://127.0.0.1:{port}"
    try:
        wait_until_up(url + "/ping", proc, tmp_path / "serve.log")
        yield url
    finally:
        os.killpg(proc.pid, signal.SIGKILL)  # the server and its workers: nothing to shut down cleanly
        proc.wait(timeout=30)
        log.close()


def invoke(url: str, imu: np.ndarray, dvl: np.ndarray) -> tuple[int, dict]:
    body = json.dumps({"inputs": {"imu": imu.tolist(), "dvl": dvl.tolist()}}).encode()
    request = urllib.request.Request(url + "/invocations", body, {"Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(request, timeout=60) as response:
            return response.status, json.loads(response.read())
    except urllib.error.HTTPError as err:
        return err.code, json.loads(err.read())


def test_mlflow_models_serve_answers_with_the_modules_forecast(entry, server):
    outputs, _, test = entry
    v, flag = expected(outputs, test["imu"], test["dvl_past"])
    rows = [*np.flatnonzero(flag == 0)[:2], np.flatnonzero(flag != 0)[0]]  # the network twice, then MA
    imu, dvl = test["imu"][rows], test["dvl_past"][rows]
    status, answer = invoke(server, imu, dvl)
    assert status == 200, answer
    np.testing.assert_allclose(np.array(answer["predictions"]["velocity"]), v[rows], rtol=0, atol=1e-5)
    assert answer["predictions"]["flag"] == flag[rows].tolist() and answer["predictions"]["flag"][:2] == [0, 0]
    # The network's standard deviation is the validation missions' calibration at the first missing epoch; MA's
    # (the flagged row) its own, from the noise model and the spread of its past vectors.
    scales = json.loads(outputs.validation.read_text())["variance_scales"]
    std = np.array(answer["predictions"]["std"])
    np.testing.assert_allclose(std[:2], np.sqrt([scales["st_beamsnet"][0]] * 2), rtol=1e-5)
    r = measurement_variance(NoiseConfig())
    ma = np.sqrt((r + dvl[2].astype(np.float64).var(axis=0)) / 3 * np.asarray(scales["ma"][0]))
    np.testing.assert_allclose(std[2], ma, rtol=1e-5)
    # Its Student-t's degrees of freedom: the network's and MA's of the same calibration, at the same step.
    dof = json.loads(outputs.validation.read_text())["variance_dof"]
    answered = np.array(answer["predictions"]["dof"])
    np.testing.assert_allclose(answered, [dof["st_beamsnet"][0]] * 2 + [dof["ma"][0]], rtol=1e-6)
    bad = dvl.copy()
    bad[0, 0, 0] = np.nan  # what model.ts refuses, the server refuses with its message
    status, answer = invoke(server, imu, bad)
    assert status == 400 and "dvl holds NaN or inf" in answer["message"], answer
