"""The DVL step-bias test: a step injected into a real log is flagged, the real logs as they are are not, and on a
synthetic turn with a known answer the statistic is the one the filter's variances give."""

import shutil
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pandas as pd
import pytest
from scipy.special import chdtri

from stbeamsnet.data.ingest import IngestConfig, ingest
from stbeamsnet.data.innovation import bias_faults, bias_test, check_bias
from stbeamsnet.data.rawfiles import DVL_COLUMNS, IMU_COLUMNS, read_csv
from stbeamsnet.data.validity import check_dvl, fault_counts, invalid_summary
from stbeamsnet.errors import ConfigError, RawLogError

REAL = Path(__file__).resolve().parents[2].parent / "shared" / "data" / "snapir-akit"
needs_real = pytest.mark.skipif(not REAL.is_dir(), reason=f"real Snapir logs not found at {REAL}")
BIAS = IngestConfig()  # the ingest.bias_* keys, as conf/config.yaml sets them (a test keeps the two equal)


def real(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Return the IMU (T, 7) and DVL (N, 4) rows of real trajectory k."""
    folder = REAL / f"Trajectory{k}"
    return read_csv(folder / f"IMU_trajectory{k}.csv", IMU_COLUMNS), read_csv(
        folder / f"DVL_trajectory{k}.csv", DVL_COLUMNS
    )


def faults(imu, dvl, v=None, fault=None, cfg=BIAS) -> np.ndarray:
    v = dvl[:, 1:4] if v is None else v
    fault = np.full(len(dvl), "", dtype="<U8") if fault is None else fault
    return bias_faults(imu[:, 0], imu[:, 1:7], dvl[:, 0], v, fault, cfg)


@needs_real
@pytest.mark.parametrize("k", [3, 8])  # 8: the real log that comes closest to the limit (benchmarks/bias_flags.py)
def test_a_step_on_x_from_epoch_150_is_flagged_and_the_log_as_it_is_never(k):
    imu, dvl = real(k)
    assert fault_counts(faults(imu, dvl))["bias"] == 0
    v = dvl[:, 1:4].copy()
    v[150:, 0] += 0.5
    flagged = np.flatnonzero(faults(imu, dvl, v) == "bias")
    assert flagged.min() == 150  # none before the step
    assert len(flagged) >= 0.9 * (len(v) - 150)  # 249 of 250: the last epoch's interval ends past the IMU's


@needs_real
def test_an_outage_is_carried_through_without_flags_and_masked_values_never_enter():
    imu, dvl = real(8)
    fault = np.full(len(dvl), "", dtype="<U8")
    fault[100:130] = "sentinel"  # 30 s of bottom lock lost
    v = dvl[:, 1:4].copy()
    v[100:130] = -32.768
    out = faults(imu, dvl, v, fault)
    assert (out[100:130] == "sentinel").all() and (out[:100] == "").all() and (out[130:] == "").all()
    assert (fault[100:130] == "sentinel").all() and (fault[:100] == "").all()  # the input is left as it was


def turning_mission(n: int = 100, rate_radps: float = 0.05, pitch_rad: float = 0.05, speed_mps: float = 2.0):
    """Return (t_imu, imu (T, 6), t_dvl, v_dvl) of a turn about the vertical at a constant pitch and body velocity,
    whose IMU prediction is exact: f = omega x v - g_b, and g_b lies along omega, so the turn leaves it as it is."""
    t_imu, t_dvl = np.arange(100 * (n - 1) + 1) / 100.0, np.arange(n, dtype=np.float64)
    v = np.tile([speed_mps, 0.0, 0.0], (n, 1))
    up = np.array([-np.sin(pitch_rad), 0.0, np.cos(pitch_rad)])  # z down: gravity g_b = 9.81 up
    omega, g_b = rate_radps * up, 9.81 * up
    imu = np.tile(np.concatenate([np.cross(omega, v[0]) - g_b, omega]), (len(t_imu), 1))
    return t_imu, imu, t_dvl, v


SYNTHETIC = SimpleNamespace(**{**vars(BIAS), "bias_lag_s": 0.0})  # a steady motion: every lag predicts it


def test_on_a_synthetic_turn_the_step_statistic_is_the_filters_own():
    t_imu, imu, t_dvl, v = turning_mission()
    flags, stat, signs, _ = bias_test(t_imu, imu, t_dvl, v, np.ones(len(v), bool), SYNTHETIC)
    assert signs == (1.0, 1.0, 1.0)  # the only pattern that predicts it
    assert not flags.any() and np.nanmax(stat) < 1e-12
    v[50:, 0] += 0.5
    flags, stat, _, _ = bias_test(t_imu, imu, t_dvl, v, np.ones(len(v), bool), SYNTHETIC)
    assert np.flatnonzero(flags).tolist() == list(range(50, 100))
    # The x variance before the step: P = R, then each interval adds q + (c |theta|)^2 + beta and updates.
    R, q = BIAS.bias_r_mps[0] ** 2, BIAS.bias_q_mps[0] ** 2 + (BIAS.bias_turn_mps_per_rad[0] * 0.05) ** 2
    P = R
    for _ in range(49):
        P = (P + q + BIAS.bias_accel_mps2**2) * R / (P + q + BIAS.bias_accel_mps2**2 + R)
    S = P + q + BIAS.bias_accel_mps2**2 + R
    assert stat[50] == pytest.approx(0.5**2 / S, rel=1e-6)
    assert stat[50] > chdtri(3, BIAS.bias_alpha) > stat[49]


def test_a_step_back_ends_the_bias():
    t_imu, imu, t_dvl, v = turning_mission()
    v[40:70, 0] += 0.5
    flags = bias_test(t_imu, imu, t_dvl, v, np.ones(len(v), bool), SYNTHETIC)[0]
    assert np.flatnonzero(flags).tolist() == list(range(40, 70))


def test_refusal_names_the_bias_and_bad_settings_raise_one_line_errors(tmp_path):
    fault = np.full(20, "", dtype="<U8")
    fault[12:] = "bias"
    dvl = np.column_stack([np.arange(20.0), np.ones((20, 3))])
    cfg = SimpleNamespace(**{**vars(BIAS), "invalid_dvl": "refuse", "min_epochs": 10})
    with pytest.raises(
        RawLogError,
        match=r"lines 14-21: 8 DVL epochs with a velocity change the IMU did not see.*"
        r"a DVL step bias or drift; 8 invalid DVL epochs in all \(bias 8\)",
    ):
        check_dvl(tmp_path / "DVL.csv", dvl, fault, np.ones(20), cfg)
    check_bias(BIAS)
    off = SimpleNamespace(**{**vars(BIAS), "bias_alpha": 0.0})  # the test switched off
    imu, dvl = real(3)
    shifted = dvl[:, 1:4] + np.where(np.arange(len(dvl))[:, None] >= 150, [0.5, 0.0, 0.0], 0.0)
    assert (bias_faults(imu[:, 0], imu[:, 1:7], dvl[:, 0], shifted, np.full(len(dvl), ""), off) == "").all()
    for key, value, message in [
        ("bias_alpha", 1.0, r"ingest: needs 0 <= bias_alpha < 1 \(0: no test\)"),
        ("bias_r_mps", (0.03, 0.0, 0.03), r"ingest.bias_r_mps must be three values"),
        ("bias_axes", (1, 2, 1), r"ingest.bias_axes must be \[\] or three signs"),
    ]:
        with pytest.raises(ConfigError, match=message) as error:
            check_bias(SimpleNamespace(**{**vars(BIAS), key: value}))
        assert "\n" not in str(error.value)


def test_ingest_masks_a_step_bias_on_a_real_mission_and_counts_it(tmp_path):
    mission = tmp_path / "raw" / "Trajectory3"
    shutil.copytree(REAL / "Trajectory3", mission)
    dvl = mission / "DVL_trajectory3.csv"
    df = pd.read_csv(dvl)
    df.loc[150:, "DVL X [m/s]"] += 0.5  # epoch 150 on: line 152
    df.to_csv(dvl, index=False, float_format="%.17g")
    counts = ingest(mission.parent, tmp_path / "ingested", IngestConfig())
    table = pd.read_parquet(tmp_path / "ingested" / "Trajectory3.parquet")
    flagged = table.loc[table["dvl_fault"] == "bias", "epoch"].to_numpy()
    assert counts["Trajectory3"]["bias"] == len(flagged) >= 0.9 * 250 and flagged.min() == 150
    assert not table.loc[table["epoch"] < 150, "dvl_fault"].astype(bool).any()
    assert table.loc[table["dvl_fault"] == "bias", "dvl_x"].isna().all()  # masked: an outage downstream
    assert "Trajectory3 " in invalid_summary(counts) and f"bias {len(flagged)}" in invalid_summary(counts)
