import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.data.calibrate import STATS, compare, folder_stats, mission_stats, report
from stbeamsnet.data.ingest import IngestConfig, window_columns
from stbeamsnet.data.sensors import write_missions
from stbeamsnet.data.simulate import SimConfig

ROOT = Path(__file__).resolve().parents[2]
REAL = ROOT.parent / "shared" / "data" / "snapir-akit"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"real Snapir logs not found at {REAL}")


def canonical(dvl: np.ndarray, gyro_z: np.ndarray, window: int = 4) -> pd.DataFrame:
    """Return a canonical table with the given DVL rows and a constant GYRO Z per interval."""
    n = len(dvl)
    table = pd.DataFrame(
        {
            "epoch": np.arange(1, n + 1),
            "t_s": np.arange(1, n + 1, dtype=float),
            "dvl_x": dvl[:, 0],
            "dvl_y": dvl[:, 1],
            "dvl_z": dvl[:, 2],
        }
    )
    for name in ("gt_lon", "gt_lat", "gt_vn", "gt_ve", "gt_vd", "gt_roll", "gt_pitch"):
        table[name] = 0.0
    table["gt_alt"] = -10.0 - np.arange(n) * 0.5  # 0.5 m deeper each epoch
    table["gt_yaw"] = np.mod(np.arange(n) * np.deg2rad(3.0), 2 * np.pi)  # 3 deg/s, wrapping
    imu = np.zeros((n, 6, window))
    imu[:, 1] = 0.1  # a roll trim
    imu[:, 2] = -9.8
    imu[:, 5] = gyro_z[:, None]
    return pd.concat([table, pd.DataFrame(imu.reshape(n, -1), columns=window_columns(window))], axis=1)


def test_mission_stats_measure_known_values():
    n = 40
    dvl = np.zeros((n, 3))
    dvl[:, 0] = 2.0
    dvl[20:, 0] = 2.3  # one speed step of 0.3 m/s
    gyro_z = np.linspace(-0.2, 0.2, n)
    dvl[:, 1] = -3.0 * gyro_z + 0.05  # sway of 3 m per rad/s
    stats = mission_stats(canonical(dvl, gyro_z), window=4)
    speed = np.linalg.norm(dvl, axis=1)
    assert stats["speed_mean_mps"] == pytest.approx(speed.mean())
    assert stats["dvl_y_per_gyro_z_m"] == pytest.approx(-3.0)
    # Forecasting epochs 3..39 from the three before: only the epochs after the step are wrong.
    last_err = np.linalg.norm(dvl[2:-1], axis=1) - speed[3:]
    ma_err = np.linalg.norm((dvl[:-3] + dvl[1:-2] + dvl[2:-1]) / 3, axis=1) - speed[3:]
    assert stats["last_rmse_mps"] == pytest.approx(np.sqrt(np.mean(last_err**2)))
    assert stats["ma3_rmse_mps"] == pytest.approx(np.sqrt(np.mean(ma_err**2)))
    assert stats["ma3_rmse_mps"] > stats["last_rmse_mps"] > 0
    assert stats["depth_span_m"] == pytest.approx(0.5 * (n - 1))
    assert stats["heading_rate_dps"] == pytest.approx(3.0)  # through the wraps of yaw
    assert stats["gyro_z_std_rps"] == pytest.approx(gyro_z.std())
    assert stats["acc_y_mean_mps2"] == pytest.approx(0.1)
    assert stats["acc_noise_mps2"] == pytest.approx(0.0, abs=1e-12)  # constant inside each interval
    assert set(stats) == set(STATS)


def test_compare_flags_simulated_medians_outside_the_real_range():
    real = pd.DataFrame({"speed_mean_mps": [1.7, 2.0, 2.2], "ma3_rmse_mps": [0.03, 0.06, 0.12]})
    sim = pd.DataFrame({"speed_mean_mps": [1.9, 2.1, 2.6], "ma3_rmse_mps": [0.01, 0.02, 0.025]})
    table = compare(real, sim)
    assert table.loc["speed_mean_mps", "inside"] and not table.loc["ma3_rmse_mps", "inside"]
    assert table.loc["speed_mean_mps", "sim_median"] == pytest.approx(2.1)
    assert table.loc["ma3_rmse_mps", "real_max"] == pytest.approx(0.12)


def test_report_is_json_ready_and_names_the_parameter(tmp_path):
    folder = write_missions(SimConfig(n_missions=2, duration_s=40.0), seed=1, out_dir=tmp_path / "raw")[0].parent
    stats = folder_stats(folder, IngestConfig())
    assert list(stats.index) == ["Trajectory1", "Trajectory2"] and list(stats.columns) == list(STATS)
    data, markdown = report(stats, stats, "a", "b")
    json.dumps(data)
    assert data["inside"] == data["n_stats"] == len(STATS)
    assert "`sway_per_yaw_rate_m`" in markdown and markdown.count("\n| `") == len(STATS)


def test_calibrate_command_writes_its_report(tmp_path):
    raw = write_missions(SimConfig(n_missions=2, duration_s=30.0), seed=2, out_dir=tmp_path / "raw")[0].parent
    out_json, out_md = tmp_path / "cal.json", tmp_path / "cal.md"
    done = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.calibrate",
            f"++calibrate.real_dir={raw}",
            f"++calibrate.sim_dir={raw}",
            f"++calibrate.out_json={out_json}",
            f"++calibrate.out_md={out_md}",
            f"hydra.run.dir={tmp_path / 'hydra'}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        env={**os.environ, "HYDRA_FULL_ERROR": "1"},
    )
    assert done.returncode == 0, done.stderr[-2000:]
    data = json.loads(out_json.read_text())
    assert data["inside"] == len(STATS)  # a folder matches itself
    assert set(data["missions"]["real"]) == {"Trajectory1", "Trajectory2"}
    assert out_md.read_text().startswith("# Simulator calibration")
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "pipeline.calibrate",
            f"++calibrate.real_dir={tmp_path / 'none'}",
            f"++calibrate.out_json={out_json}",
            f"hydra.run.dir={tmp_path / 'hydra'}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "raw folder does not exist" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def real_stats():
    """The nine real logs' statistics, read once for the tests that compare against them."""
    return folder_stats(REAL, IngestConfig())


@needs_real
def test_real_logs_give_the_readme_facts(real_stats):
    stats = real_stats
    assert len(stats) == 9
    # ../shared/data/snapir-akit/README.md: speed means 1.69 .. 2.26, stds 0.14 .. 0.40,
    # DVL Y stds 0.22 .. 0.44, GYRO Z stds 0.02 .. 0.10, MA 0.027 .. 0.127, last value 0.018 .. 0.071.
    for name, lo, hi in (
        ("speed_mean_mps", 1.685, 2.265),
        ("speed_std_mps", 0.135, 0.405),
        ("dvl_y_std_mps", 0.215, 0.445),
        ("gyro_z_std_rps", 0.015, 0.105),
        ("ma3_rmse_mps", 0.0265, 0.1275),
        ("last_rmse_mps", 0.0175, 0.0715),
    ):
        assert stats[name].min() >= lo and stats[name].max() <= hi, name
        assert stats[name].max() - stats[name].min() > 0.4 * (hi - lo), name  # spans the range, not one value


@needs_real
def test_default_simulation_falls_inside_the_real_logs(tmp_path, real_stats):
    cfg = SimConfig()
    folder = write_missions(cfg, seed=42, out_dir=tmp_path / "raw")[0].parent
    table = compare(real_stats, folder_stats(folder, IngestConfig()))
    assert table["inside"].all(), table.loc[~table["inside"], ["real_min", "real_max", "sim_median"]].to_string()
