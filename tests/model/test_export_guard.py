"""The exported forecaster's input checks: never NaN; a clear error, or the moving average with a flag."""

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
from stbeamsnet.model.export import FLAGS, export_torchscript, input_ranges, load_exported
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.training import ForecastModule, forecast
from tables import DVL, IMU, STATS, mission_table

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def guarded(tmp_path_factory):
    torch.manual_seed(0)
    module = ForecastModule(
        asdict(ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False)),
        STATS,
        imu_len=10,
        dvl_len=3,
    ).eval()
    path = export_torchscript(module, tmp_path_factory.mktemp("guarded") / "model.ts", ranges=input_ranges(IMU, DVL))
    model, meta = load_exported(path)
    return module, model, meta, path


def run(model, imu, dvl):
    with torch.no_grad():
        v, flag = model.forecast_flagged(torch.from_numpy(imu), torch.from_numpy(dvl))
        assert torch.equal(model(torch.from_numpy(imu), torch.from_numpy(dvl)), v)  # forward answers the same
    return v.numpy(), flag.numpy()


def test_inputs_inside_the_training_ranges_get_the_network_unchanged(guarded):
    module, model, meta, _ = guarded
    v, flag = run(model, IMU[:8], DVL[:8])
    assert (flag == 0).all()
    np.testing.assert_allclose(v, forecast(module, IMU[:8], DVL[:8]), rtol=0, atol=1e-6)
    assert meta["guard"]["flags"] == {str(k): name for k, name in FLAGS.items()}
    assert meta["guard"]["range_margin"] == 0.5 and len(meta["guard"]["training_ranges"]["imu_min"]) == 6


def corrupt(kind: str) -> tuple[np.ndarray, np.ndarray]:
    imu, dvl = IMU[:4].copy(), DVL[:4].copy()
    if kind == "imu nan":
        imu[1, 3, 0] = np.nan
    elif kind == "imu inf":
        imu[1, 9, 5] = np.inf
    elif kind == "gyro in deg/s":
        imu[1, :, 3:] *= 180 / np.pi * 10
    elif kind == "dvl in cm/s":
        dvl[1] *= 100
    return imu, dvl


@pytest.mark.parametrize("kind, flag", [("imu nan", 1), ("imu inf", 1), ("gyro in deg/s", 2), ("dvl in cm/s", 3)])
def test_a_bad_row_gets_the_moving_average_and_a_flag_the_others_the_network(guarded, kind, flag):
    module, model, _, _ = guarded
    imu, dvl = corrupt(kind)
    v, flags = run(model, imu, dvl)
    assert np.isfinite(v).all()
    assert flags.tolist() == [0, flag, 0, 0]
    np.testing.assert_allclose(v[1], dvl[1].mean(axis=0), rtol=0, atol=1e-6)
    keep = [0, 2, 3]
    np.testing.assert_allclose(v[keep], forecast(module, imu[keep], dvl[keep]), rtol=0, atol=1e-6)


@pytest.mark.parametrize(
    "imu_shape, dvl_shape, nan_dvl, message",
    [
        (
            (2, 9, 6),
            (2, 3, 3),
            False,
            "imu must be (B, 10, 6): acc_x, acc_y, acc_z, gyro_x, gyro_y, gyro_z; got [2, 9, 6]",
        ),
        ((2, 10), (2, 3, 3), False, "imu must be (B, 10, 6): acc_x, acc_y, acc_z, gyro_x, gyro_y, gyro_z; got [2, 10]"),
        ((2, 10, 6), (2, 2, 3), False, "dvl must be (B, 3, 3): the past DVL vectors; got [2, 2, 3]"),
        ((2, 10, 6), (3, 3, 3), False, "imu holds 2 rows and dvl 3"),
        ((2, 10, 6), (2, 3, 3), True, "dvl holds NaN or inf: give the last valid vectors (or forecasts)"),
    ],
)
def test_what_no_method_can_answer_is_a_clear_error(guarded, imu_shape, dvl_shape, nan_dvl, message):
    _, model, _, _ = guarded
    imu, dvl = torch.zeros(imu_shape), torch.ones(dvl_shape)
    if nan_dvl:
        dvl[0, 1, 2] = float("nan")
    for call in (model, model.forecast_flagged, model.flags):
        with pytest.raises(torch.jit.Error) as err:
            call(imu, dvl)
        assert message in str(err.value).strip().splitlines()[-1]


def test_without_training_ranges_only_shape_and_finiteness_are_checked(guarded, tmp_path):
    module, _, _, _ = guarded
    model, meta = load_exported(export_torchscript(module, tmp_path / "model.ts"))
    imu, dvl = corrupt("gyro in deg/s")
    assert run(model, imu, dvl)[1].tolist() == [0, 0, 0, 0]
    assert run(model, *corrupt("imu nan"))[1].tolist() == [0, 1, 0, 0]
    assert meta["guard"]["training_ranges"] is None


def test_example_prints_the_flag_and_a_one_line_error(guarded, tmp_path):
    module, _, _, _ = guarded
    part = build_windows(
        mission_table(30, window=10), "M", DatasetConfig(), OutageConfig(), mission_seed(1, "M"), window=10
    )
    path = export_torchscript(module, tmp_path / "model.ts", ranges=input_ranges(part["imu"], part["dvl_past"]))
    part["imu"][1, -6, 2] = np.nan  # the second second of the outage has a broken IMU sample (its newest interval)
    save(concat([part]), tmp_path / "samples.npz")
    env = {**os.environ, "PYTHONPATH": ""}
    cmd = [sys.executable, str(ROOT / "examples/onboard_forecast.py"), str(path)]
    done = subprocess.run(
        [*cmd, str(tmp_path / "samples.npz"), "--seconds", "3"], env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-2000:]
    rows = done.stdout.splitlines()
    assert rows[0].split()[-1] == "flag"
    assert rows[1].split()[7] == "0" and rows[2].split()[7:] == ["1", "imu", "not", "finite:", "MA"]
    part["dvl_past"][0, 0, 0] = np.nan  # the vectors before the outage: nothing to forecast from
    save(concat([part]), tmp_path / "samples.npz")
    done = subprocess.run([*cmd, str(tmp_path / "samples.npz")], env=env, capture_output=True, text=True)
    assert done.returncode == 1 and done.stdout == ""
    assert done.stderr.strip().splitlines() == [
        "error: builtins.ValueError: dvl holds NaN or inf: give the last valid vectors (or forecasts), "
        "not invalid epochs"
    ]
