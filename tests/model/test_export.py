import ast
import json
import os
import subprocess
import sys
from dataclasses import asdict
from pathlib import Path

import numpy as np
import pytest
import torch

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows, mission_seed
from stbeamsnet.data.samples import concat, save
from stbeamsnet.model.export import export_torchscript, load_exported
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.training import ForecastModule, forecast
from tables import STATS, mission_table

ROOT = Path(__file__).resolve().parents[2]


def export(folder: Path, target: str = "residual") -> tuple[ForecastModule, Path]:
    torch.manual_seed(0)
    module = ForecastModule(
        asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False)),
        STATS,
        imu_len=10,
        dvl_len=3,
        target=target,
        imu_intervals=2,
    ).eval()
    if target == "ridge":  # a regression that moves every output, so that the export must carry it
        module.ridge_w.copy_(0.3 * torch.randn_like(module.ridge_w))
        module.ridge_b.copy_(torch.randn(3))
    return module, export_torchscript(module, folder / "model.ts", {"fold": "Trajectory1"})


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    return export(tmp_path_factory.mktemp("export"))


@pytest.mark.parametrize("target", ["residual", "ridge", "velocity"])
def test_exported_file_forecasts_as_the_module_from_raw_arrays(tmp_path, target):
    module, path = export(tmp_path, target)
    loaded, meta = load_exported(path)
    rng = np.random.default_rng(1)
    for batch in (1, 9):  # traced on 2: any batch size
        imu = (np.array(STATS["imu_mean"]) + rng.normal(size=(batch, 10, 6))).astype(np.float32)
        dvl = (np.array(STATS["v_mean"]) + 0.2 * rng.normal(size=(batch, 3, 3))).astype(np.float32)
        with torch.no_grad():
            out = loaded(torch.from_numpy(imu), torch.from_numpy(dvl)).numpy()
        expected = forecast(module, imu, dvl)
        np.testing.assert_allclose(out, expected, rtol=0, atol=1e-6)
        assert np.abs(expected - dvl.mean(axis=1)).max() > 1e-3  # the network does contribute
    assert meta["inputs"]["imu"]["shape"] == ["B", 10, 6] and meta["inputs"]["dvl"]["shape"] == ["B", 3, 3]
    assert meta["fold"] == "Trajectory1" and meta["target"] == module.hparams.target and meta["model"]["D"] == 8


def test_example_runs_on_the_file_alone(exported, tmp_path):
    _, path = exported
    source = (ROOT / "examples/onboard_forecast.py").read_text()
    imported = {
        a.name.split(".")[0] for node in ast.walk(ast.parse(source)) if isinstance(node, ast.Import) for a in node.names
    }
    imported |= {node.module.split(".")[0] for node in ast.walk(ast.parse(source)) if isinstance(node, ast.ImportFrom)}
    assert imported <= {"argparse", "json", "numpy", "torch"}
    # A project that cannot be imported proves it at run time too.
    (tmp_path / "stbeamsnet").mkdir()
    (tmp_path / "stbeamsnet" / "__init__.py").write_text("raise ImportError('the example must not import the project')")
    part = build_windows(
        mission_table(30, window=10), "M", DatasetConfig(), OutageConfig(), mission_seed(1, "M"), window=10
    )
    save(concat([part]), tmp_path / "samples.npz")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    done = subprocess.run(
        [
            sys.executable,
            str(ROOT / "examples/onboard_forecast.py"),
            str(path),
            str(tmp_path / "samples.npz"),
            "--seconds",
            "4",
        ],
        env=env,
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    lines = done.stdout.splitlines()
    assert len(lines) == 5 and lines[0].split()[:2] == ["t", "[s]"]
    true_speed = float(lines[1].split()[5])
    assert true_speed == pytest.approx(np.linalg.norm(part["target"][0]), abs=1e-3)


def test_latency_benchmark_prints_each_runtimes_latency_and_accuracy_cost():
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks/export_latency.py"), "--imu-len", "10", "--rows", "16"]
        + ["--calls", "30", "--warmup", "3"],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout)
    assert result["threads"] == 1 and result["calls"] == 30 and result["inputs"]["imu"] == [1, 10, 6]
    runtimes = result["runtimes"]
    assert {"eager", "torchscript", "onnxruntime_disable", "onnxruntime_all"} <= set(runtimes)
    for entry in runtimes.values():
        assert 0 < entry["min_ms"] <= entry["median_ms"] <= entry["p90_ms"] <= entry["p99_ms"]
    assert runtimes["eager"]["max_abs_diff_mps"] == 0
    assert runtimes["onnxruntime_all"]["max_abs_diff_mps"] <= 1e-5
    assert runtimes[result["onboard_path"]]["max_abs_diff_mps"] <= 1e-5
    if "onnxruntime_int8_all" in runtimes:  # int8 rounds the weights: a cost, but a small one
        assert 1e-5 < runtimes["onnxruntime_int8_all"]["max_abs_diff_mps"] < 0.05
