import dataclasses

import numpy as np
import pytest

from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.dataset import (
    DatasetConfig,
    OutageConfig,
    build_windows,
    check_scenario,
    mission_seed,
    outage_mask,
)
from stbeamsnet.data.ingest import imu_window_array
from stbeamsnet.data.samples import training_mask
from stbeamsnet.errors import ConfigError
from tables import mission_table

CLEAN = DatasetConfig(noise=NoiseConfig(scale_factor=0, bias_mps=0, std_mps=0))


def test_outage_every_period_with_measured_history():
    epoch = np.arange(1, 21)
    assert epoch[outage_mask(epoch, OutageConfig(4, 1))].tolist() == [4, 8, 12, 16, 20]
    assert epoch[outage_mask(epoch, OutageConfig(6, 2))].tolist() == [6, 7, 12, 13, 18, 19]


def test_scenario_refuses_a_period_shorter_than_the_history():
    check_scenario(DatasetConfig(n_past=3), OutageConfig(4, 1))
    with pytest.raises(ConfigError, match="outage.period_s=3 is too short"):
        check_scenario(DatasetConfig(n_past=3), OutageConfig(3, 1))
    with pytest.raises(ConfigError, match="outage.period_s=4 is too short"):
        check_scenario(DatasetConfig(n_past=3), OutageConfig(4, 2))


def test_windows_hold_the_right_epochs():
    table = mission_table(30, window=10)
    s = build_windows(table, "M", CLEAN, OutageConfig(4, 1), np.random.default_rng(0), window=10)
    assert s["imu"].shape == (27, 40, 9) and s["dvl_past"].shape == (27, 3, 3) and s["target"].shape == (27, 3)
    i = int(np.flatnonzero(s["epoch"] == 8)[0])
    v = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy()
    rows = {e: r for r, e in enumerate(table["epoch"])}
    np.testing.assert_allclose(s["target"][i], v[rows[8]], rtol=1e-6)
    np.testing.assert_allclose(s["dvl_past"][i], v[[rows[5], rows[6], rows[7]]], rtol=1e-6)
    # The IMU of the intervals (t4, t5] .. (t7, t8], oldest first: up to the oldest past vector, then on to the target.
    windows = imu_window_array(table, 10)
    np.testing.assert_allclose(s["imu"][i, :, :6], np.concatenate([windows[rows[e]] for e in (5, 6, 7, 8)]), rtol=1e-6)
    assert s["is_outage"][i] and not s["is_outage"][i - 1]
    assert s["dt_s"][i] == pytest.approx(1.0025)


def test_noise_reaches_the_history_but_not_the_target():
    table = mission_table(30, window=10)
    s = build_windows(table, "M", DatasetConfig(), OutageConfig(), mission_seed(42, "M"), window=10)
    v = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy()
    np.testing.assert_allclose(s["target"], v[3:], rtol=1e-6)
    err = s["dvl_past"][:, -1] - v[2:-1]
    assert 0.03 < err[:, 0].std() < 0.15


def test_mission_noise_does_not_depend_on_other_missions():
    a = mission_seed(42, "Trajectory2").normal(size=5)
    assert np.array_equal(a, mission_seed(42, "Trajectory2").normal(size=5))
    assert not np.array_equal(a, mission_seed(42, "Trajectory3").normal(size=5))


def test_training_mask_modes():
    table = mission_table(30, window=10)
    s = build_windows(table, "M", CLEAN, OutageConfig(), np.random.default_rng(0), window=10)
    assert training_mask(s, ["M"], "all").sum() == 27
    assert training_mask(s, ["M"], "outage").sum() == s["is_outage"].sum() == 7
    assert training_mask(s, ["other"], "all").sum() == 0


def test_one_imu_interval_is_the_papers_window_and_more_than_the_history_is_refused():
    table = mission_table(30, window=10)
    one = dataclasses.replace(CLEAN, imu_intervals=1)
    s = build_windows(table, "M", one, OutageConfig(4, 1), np.random.default_rng(0), window=10)
    three = build_windows(table, "M", CLEAN, OutageConfig(4, 1), np.random.default_rng(0), window=10)
    np.testing.assert_array_equal(s["imu"], three["imu"][:, -10:])
    with pytest.raises(ConfigError, match="dataset.imu_intervals must be between 1 and dataset.n_past \\+ 1 = 4"):
        check_scenario(dataclasses.replace(CLEAN, imu_intervals=5), OutageConfig(4, 1))


def test_the_mirror_image_of_a_turn_is_the_same_turn_the_other_way():
    from stbeamsnet.data.samples import mirrored

    s = build_windows(mission_table(30, window=10), "M", CLEAN, OutageConfig(4, 1), np.random.default_rng(0), window=10)
    m = mirrored(s)
    np.testing.assert_array_equal(m["target"][:, 1], -s["target"][:, 1])  # sway velocity flips
    np.testing.assert_array_equal(m["dvl_past"][..., [0, 2]], s["dvl_past"][..., [0, 2]])
    np.testing.assert_array_equal(m["imu"][..., [1, 3, 5]], -s["imu"][..., [1, 3, 5]])  # acc y, roll and yaw rates
    np.testing.assert_array_equal(m["imu"][..., [0, 2, 4]], s["imu"][..., [0, 2, 4]])  # acc x, z, pitch rate
    np.testing.assert_array_equal(m["imu"][..., [6, 7, 8]], s["imu"][..., [6, 7, 8]] * [1, -1, 1])  # a vector
    assert m["epoch"] is s["epoch"] and np.array_equal(mirrored(m)["imu"], s["imu"])  # twice is the identity
