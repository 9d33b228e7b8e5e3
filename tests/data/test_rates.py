"""Tests of sensor rates: an IMU at any rate resampled to the model's (stbeamsnet.data.resample), a DVL at m times
the model's rate forecast at its own rate through m phases (data/ingest.py, data/dataset.py: phases)."""

import shutil
from fractions import Fraction
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.signal import resample_poly
from test_layout import first_minute, frames

from stbeamsnet.data.dataset import PHASE_EPOCHS, DatasetConfig, OutageConfig, make_dataset
from stbeamsnet.data.ingest import IngestConfig, imu_window_array, ingest, read_mission
from stbeamsnet.data.resample import imu_at_rate
from stbeamsnet.data.samples import load
from stbeamsnet.errors import RawLogError


@pytest.fixture(scope="module")
def plain(tmp_path_factory):
    folder = first_minute(tmp_path_factory.mktemp("plain"))
    return folder, read_mission(folder, IngestConfig())


def with_imu_rate(folder: Path, dest: Path, rate_hz: int) -> Path:
    """Return a copy of a 100 Hz mission whose IMU log is at rate_hz: resampled (polyphase) on a uniform grid."""
    shutil.copytree(folder, dest)
    imu = frames(folder)["IMU"]
    t = imu["Time [s]"].to_numpy()
    dt = (t[-1] - t[0]) / (len(t) - 1)
    y = resample_poly(imu.iloc[:, 1:].to_numpy(), rate_hz, 100, axis=0, padtype="line")
    t_new = t[0] + np.arange(len(y)) * dt * 100 / rate_hz
    keep = t_new <= t[-1]
    out = pd.DataFrame(np.column_stack([t_new[keep], y[keep]]), columns=imu.columns)
    out.to_csv(dest / "IMU_trajectory1.csv", index=False, float_format="%.17g")
    return dest


@pytest.mark.parametrize("rate_hz, tol", [(50, 0.4), (200, 0.1), (400, 0.1)])
def test_an_imu_at_another_rate_is_resampled_to_the_models(plain, tmp_path, rate_hz, tol):
    folder, want = plain
    notes = []
    got = read_mission(with_imu_rate(folder, tmp_path / "Trajectory1", rate_hz), IngestConfig(), notes)
    ratio = Fraction(100, rate_hz)
    assert f"to 100 Hz (polyphase, {ratio.numerator}/{ratio.denominator} of its nominal {rate_hz} Hz)" in notes[0]
    assert got.columns.equals(want.columns) and len(got) == len(want)
    a, b = imu_window_array(got, 100)[2:-2], imu_window_array(want, 100)[2:-2]  # the filters' ends aside
    # Sample for sample: the vibration above 25 Hz (most of ACC Z's) is gone from a 50 Hz log, not from 200 or 400.
    rel = np.sqrt(((a - b) ** 2).mean(axis=(0, 1))) / b.std(axis=(0, 1))
    assert rel.max() < tol, rel
    # What the model integrates, each interval's velocity and attitude increment, is kept at every rate.
    increments = np.abs(a.mean(axis=1) - b.mean(axis=1)).max(axis=0) / b.mean(axis=1).std(axis=0)
    assert increments.max() < 0.03, increments


def test_vibration_above_the_models_nyquist_rate_is_filtered_out_not_folded_in():
    t = np.arange(0, 20, 1 / 400)
    quiet = np.column_stack([0 * t, 0 * t, -9.8 + 0 * t, 0 * t, 0 * t, 0.01 + 0 * t])
    shaken = quiet + 0.5 * np.sin(2 * np.pi * 60 * t)[:, None]  # 60 Hz: above the 50 Hz Nyquist rate of 100 Hz
    out = imu_at_rate(Path("imu.csv"), np.column_stack([t, shaken]), 100.0, (40.0, 1000.0))
    assert np.allclose(np.diff(out[:, 0]), 0.01)
    inner = slice(50, -50)  # the filter's edges aside
    residual = out[inner, 1:] - quiet[::4][: len(out)][inner]
    dropped = shaken[::4][inner] - quiet[::4][inner]  # every 4th sample: the 60 Hz folds to 40 Hz, undamped
    assert np.sqrt((residual**2).mean()) < 0.05 * np.sqrt((dropped**2).mean())
    assert np.sqrt((dropped**2).mean()) > 0.3


def test_an_imu_rate_outside_the_range_is_refused_naming_it(plain, tmp_path):
    folder, _ = plain
    mission = with_imu_rate(folder, tmp_path / "Trajectory1", 25)
    with pytest.raises(RawLogError, match=r"IMU_trajectory1\.csv: IMU at 25 Hz .* outside .* \[40, 1000\] Hz"):
        read_mission(mission, IngestConfig(max_imu_gap_s=0.05))


# ---------------------------------------------------------------- DVL rates


def with_dvl_rate(folder: Path, dest: Path, m: int) -> Path:
    """Return a copy of a 1 Hz mission whose DVL is at m Hz: m - 1 epochs interpolated into every interval, the
    measured ones kept (the clean vectors the noise model is applied to), the GT at the same epochs."""
    shutil.copytree(folder, dest)
    for kind in ("DVL", "GT"):
        df = frames(folder)[kind]
        t = df["Time [s]"].to_numpy()
        t_new = np.concatenate([t[:-1, None] + (np.arange(m) / m)[None, :] * np.diff(t)[:, None], t[-1:, None]], None)
        cols = {c: np.interp(t_new, t, df[c].to_numpy()) for c in df.columns}
        if kind == "GT":  # yaw wraps at 2 pi: interpolate it unwrapped
            cols["Yaw [rad]"] = np.mod(np.interp(t_new, t, np.unwrap(df["Yaw [rad]"].to_numpy())), 2 * np.pi)
        pd.DataFrame(cols).to_csv(dest / f"{kind}_trajectory1.csv", index=False, float_format="%.17g")
    return dest


@pytest.mark.parametrize("m", [2, 5])
def test_a_dvl_at_m_times_the_models_rate_is_forecast_at_its_own_rate_its_first_phase_as_at_1_hz(plain, tmp_path, m):
    folder, want = plain
    fast = with_dvl_rate(folder, tmp_path / "fast" / "Trajectory1", m)
    table = read_mission(fast, IngestConfig())
    assert len(table) == m * (len(want) - 1) + 1  # epochs m .. 59 m: every epoch with a model interval before it
    assert table["epoch"].iloc[0] == m and np.allclose(
        np.diff(table["t_s"]), np.diff(want["t_s"]).mean() / m, rtol=1e-3
    )
    # Every row's IMU is the model's one interval (t_{k-m}, t_k]: the measured epochs' windows are the 1 Hz ones.
    pd.testing.assert_frame_equal(
        table.iloc[::m].reset_index(drop=True).drop(columns="epoch"), want.drop(columns="epoch")
    )
    outs = {}
    for name, raw in (("slow", folder.parent), ("fast", fast.parent)):
        ingest(raw, tmp_path / name / "ingested", IngestConfig())
        make_dataset(
            tmp_path / name / "ingested", tmp_path / name / "dataset", DatasetConfig(), OutageConfig(), 42, 100
        )
        outs[name] = load(tmp_path / name / "dataset" / "samples.npz")
    slow, fast_samples = outs["slow"], outs["fast"]
    first = fast_samples["epoch"] < PHASE_EPOCHS
    for name, values in slow.items():  # phase 0 is the 1 Hz mission, its noise draws included, sample for sample
        np.testing.assert_array_equal(fast_samples[name][first], values, err_msg=name)
    # Phase p's samples are p / m of an interval later, and as many outage epochs: every epoch of an outage is forecast.
    phase = fast_samples["epoch"] // PHASE_EPOCHS
    assert set(phase.tolist()) == set(range(m))
    assert [int(fast_samples["is_outage"][phase == p].sum()) for p in range(m)] == [int(slow["is_outage"].sum())] * m
    np.testing.assert_allclose(fast_samples["dt_s"], np.median(slow["dt_s"]), rtol=1e-3)


@pytest.mark.parametrize(
    "rate, message",
    [
        (1.5, r"DVL at 1\.49\d* Hz; the model forecasts at 1 Hz .* reads DVLs at 1, 2, 3, 4, 5, 6, 7, 8, 9, 10 Hz"),
        (0.5, r"DVL at 0\.49\d* Hz; .* a study of 0\.499 Hz DVL missions sets ingest\.window=20\d"),
        (20, r"DVL at 19\.9\d* Hz; .*\+- 20%\); a study of 19\.9 Hz DVL missions sets ingest\.window=5"),
    ],
)
def test_a_dvl_at_a_rate_the_model_cannot_read_is_refused_naming_it(plain, tmp_path, rate, message):
    folder, _ = plain
    mission = tmp_path / "Trajectory1"
    shutil.copytree(folder, mission)
    dvl = frames(folder)["DVL"]
    t = dvl["Time [s]"].to_numpy()
    t_new = np.arange(t[0], t[-1], np.diff(t).mean() / rate)
    pd.DataFrame({c: np.interp(t_new, t, dvl[c].to_numpy()) for c in dvl.columns}).to_csv(
        mission / "DVL_trajectory1.csv", index=False
    )
    with pytest.raises(RawLogError, match=message):
        read_mission(mission, IngestConfig())


def test_a_half_hertz_dvl_is_forecast_at_its_rate_in_a_study_of_its_own(plain, tmp_path):
    folder, want = plain
    mission = tmp_path / "Trajectory1"
    shutil.copytree(folder, mission)
    dvl = frames(folder)["DVL"]
    dvl.iloc[::2].to_csv(mission / "DVL_trajectory1.csv", index=False, float_format="%.17g")  # every other epoch
    slow = IngestConfig(window=200)  # the model at imu_rate_hz / window = 0.5 Hz
    table = read_mission(mission, slow)
    assert len(table) == len(dvl.iloc[::2]) - 1 and table["epoch"].iloc[0] == 1
    windows = imu_window_array(table, 200)  # (t_{k-1}, t_k], two seconds of IMU at 100 Hz: the 1 Hz mission's two
    one_hz = imu_window_array(want, 100)
    np.testing.assert_allclose(windows[:, 100:], one_hz[1::2][: len(table)], rtol=0, atol=1e-12)
    np.testing.assert_allclose(windows[:, :100], one_hz[0::2][: len(table)], rtol=0, atol=1e-12)
