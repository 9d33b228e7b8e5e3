"""benchmarks/velocity_change.py: which IMU term follows the DVL velocity change, on a mission built to say."""

import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS

ROOT = Path(__file__).resolve().parents[1]


def write_turning_mission(root: Path) -> None:
    """A mission whose along-track velocity changes only through the transport term: dv_x/dt = r v_y."""
    folder = root / "Trajectory1"
    folder.mkdir(parents=True)
    t = np.arange(0.0, 120.0, 0.01)
    r = 0.05 * np.sin(0.31 * t) + 0.03 * np.sin(0.07 * t + 1.0)  # yaw rate [rad/s]
    v_y = 0.3 * np.sin(0.23 * t)
    v_x = 2.0 + np.cumsum(r * v_y) * 0.01
    rng = np.random.default_rng(0)
    # f = dv/dt + omega x v - g_b, level: f_x is noise alone, f_y carries the centripetal r v_x and dv_y/dt.
    f_y = np.gradient(v_y, 0.01) + r * v_x
    f = np.column_stack([rng.normal(0, 0.05, len(t)), f_y + rng.normal(0, 0.05, len(t)), np.full(len(t), -9.8)])
    gyro = np.column_stack([rng.normal(0, 1e-3, len(t)), rng.normal(0, 1e-3, len(t)), r])
    pd.DataFrame(np.column_stack([t, f, gyro]), columns=IMU_COLUMNS).to_csv(folder / "IMU_trajectory1.csv", index=False)
    dvl = np.arange(0, len(t), 100)
    values = np.column_stack([t[dvl], v_x[dvl], v_y[dvl], np.zeros(len(dvl))])
    pd.DataFrame(values, columns=DVL_COLUMNS).to_csv(folder / "DVL_trajectory1.csv", index=False)
    pd.DataFrame(np.zeros((len(dvl), len(GT_COLUMNS))), columns=GT_COLUMNS).assign(**{GT_COLUMNS[0]: t[dvl]}).to_csv(
        folder / "GT_trajectory1.csv", index=False
    )


def test_the_transport_term_follows_the_change_it_makes_and_the_noise_does_not(tmp_path):
    write_turning_mission(tmp_path)
    out = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks/velocity_change.py"), str(tmp_path)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout.splitlines()
    assert out[0] == (
        "| mission | dv_x ~ f_x | dv_x ~ r v_y | dv_y ~ f_y - g phi | dv_x ~ a_x - (omega x v)_x | IMU axes |"
    )
    cells = out[2].strip("| ").split(" | ")
    values = [float(c) for c in cells[1:-1]]
    assert cells[0] == "Trajectory1"
    assert values[1] > 0.95  # r v_y is what moves v_x here
    assert abs(values[0]) < 0.3  # f_x is white noise
    # The whole right-hand side, in the log's own axes; its transport term in the filter is 30 s old, and here the
    # transport term is all the change there is.
    assert values[3] > 0.4 and cells[-1] == "+1 +1 +1"


def test_a_missing_folder_is_one_line_and_a_non_zero_exit(tmp_path):
    done = subprocess.run(
        [sys.executable, str(ROOT / "benchmarks/velocity_change.py"), str(tmp_path / "nowhere")],
        capture_output=True,
        text=True,
    )
    assert done.returncode == 1 and done.stderr.strip() == f"{tmp_path / 'nowhere'}: no such folder of missions"
