"""The levelling filter: gravity out of the specific force, from the IMU and DVL vectors old enough to be honest."""

import dataclasses

import numpy as np
import pytest

from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows
from stbeamsnet.data.levelling import LevellingConfig, aged_vectors, check_levelling, choose_axes, gravity
from stbeamsnet.errors import ConfigError
from tables import mission_table

G = 9.81


def pitching_vehicle(duration_s=200.0, rate_hz=100.0):
    """A vehicle at a standstill's kinematics (v = 0, so no transport term) whose pitch swings by +-5.7 degrees
    every 40 s while it accelerates along x by +-5 cm/s^2 every 15 s: f = a - g_b, with g_b exact."""
    t = np.arange(0.0, duration_s, 1.0 / rate_hz)
    theta = 0.1 * np.sin(2 * np.pi * t / 40)
    q = 0.1 * 2 * np.pi / 40 * np.cos(2 * np.pi * t / 40)
    g_b = np.stack([-G * np.sin(theta), np.zeros_like(t), G * np.cos(theta)], axis=1)  # z down, nose up > 0
    a = np.stack([0.05 * np.sin(2 * np.pi * t / 15), np.zeros_like(t), np.zeros_like(t)], axis=1)
    omega = np.stack([np.zeros_like(t), q, np.zeros_like(t)], axis=1)
    return t, a - g_b, omega, a


def test_the_levelled_acceleration_follows_the_vehicles_own_where_the_specific_force_follows_the_pitch():
    t, f, omega, a = pitching_vehicle()
    dt = np.full(len(t), t[1] - t[0])
    g_hat = gravity(f, omega, np.zeros_like(f), dt, tau_s=30.0)
    late = t > 60  # after the start-up
    err = (f + g_hat - a)[late, 0]
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    assert rms(err) < 0.15 * rms(a[late, 0])  # the low-pass keeps about 8 % of a 15 s swing
    assert rms((f - a)[late, 0]) > 10 * rms(a[late, 0])  # gravity through the pitch swamps the raw channel
    # The gyro turns the estimate as a fixed vector seen from the body: with the opposite sign it lags the pitch.
    wrong = gravity(f, -omega, np.zeros_like(f), dt, tau_s=30.0)
    assert rms((f + wrong - a)[late, 0]) > 5 * rms(err)


def test_the_transport_term_is_taken_off_what_the_accelerometer_reads():
    # A steady turn at 2 m/s: the accelerometer reads the centripetal omega x v, which is not gravity.
    t = np.arange(0.0, 120.0, 0.01)
    omega = np.tile([0.0, 0.0, 0.05], (len(t), 1))
    v = np.tile([2.0, 0.0, 0.0], (len(t), 1))
    f = np.cross(omega, v) - [0.0, 0.0, G]  # a = omega x v (dv/dt = 0), g_b = (0, 0, g)
    dt = np.full(len(t), 0.01)
    np.testing.assert_allclose(gravity(f, omega, v, dt, 30.0)[-1], [0.0, 0.0, G], atol=1e-6)
    blind = gravity(f, omega, np.zeros_like(v), dt, 30.0)[-1]  # without v: the turn is taken for a tilt
    assert np.hypot(blind[0], blind[1]) > 0.04  # of 0.1 m/s^2 centripetal, what the yaw does not turn away


def test_the_filter_uses_the_last_valid_vector_measured_dvl_age_s_epochs_before_each_interval():
    v = np.arange(10.0)[:, None] * [1.0, 0.0, 0.0]
    valid = np.ones(10, bool)
    valid[5] = False
    got = aged_vectors(v, valid, age=2)[:, 0]
    # Interval k, (t_{k-1}, t_k], uses epoch k - 3; epoch 5 is invalid and epoch 4 stands in; the first valid before.
    assert got.tolist() == [0, 0, 0, 0, 1, 2, 3, 4, 4, 6]


def test_no_window_holds_anything_of_a_dvl_vector_measured_within_dvl_age_s_epochs_of_its_target():
    table = mission_table(60, window=10)
    age = 5
    clean = DatasetConfig(noise=NoiseConfig(scale_factor=0, bias_mps=0, std_mps=0))
    cfg = dataclasses.replace(clean, levelling=LevellingConfig(dvl_age_s=age))
    before = build_windows(table, "M", cfg, OutageConfig(4, 1), np.random.default_rng(0), window=10)
    later = table.copy()
    later.loc[later["epoch"] >= 30, ["dvl_x", "dvl_y", "dvl_z"]] += 1.0  # every vector from epoch 30 on
    after = build_windows(later, "M", cfg, OutageConfig(4, 1), np.random.default_rng(0), window=10)
    same = before["epoch"] <= 30 + age  # the newest interval of the window of k uses the vector of k - 1 - age
    np.testing.assert_array_equal(after["imu"][same], before["imu"][same])
    assert not np.allclose(after["imu"][~same, -10:, 6:], before["imu"][~same, -10:, 6:])
    np.testing.assert_array_equal(after["imu"][..., :6], before["imu"][..., :6])  # the raw channels never move


def turning_logs(signs=(1, 1, 1), epochs=240, window=100, seed=0):
    """One mission's IMU windows (T, window, 6) and DVL vectors (T, 3) of a vehicle trimmed 6 degrees nose down
    that weaves about its own z axis while its speed changes, from exact kinematics; the IMU axes multiplied by
    `signs`, as a log that mirrors them would hold them."""
    rng = np.random.default_rng(seed)
    dt = 1.0 / window
    t = np.arange(epochs * window) * dt
    r = 0.08 * np.sin(2 * np.pi * t / 50 + rng.uniform(0, 6))
    omega = np.stack([np.zeros_like(t), np.zeros_like(t), r], axis=1)
    v = np.stack([2.0 + 0.2 * np.sin(2 * np.pi * t / 35), 0.3 * np.sin(2 * np.pi * t / 50), np.zeros_like(t)], axis=1)
    dv = np.gradient(v, dt, axis=0)
    # dg/dt = -omega x g about z alone: the horizontal part of g turns by -psi, psi the integrated yaw rate.
    psi = np.cumsum(r) * dt
    c = G * np.sin(0.1)
    g = np.stack([c * np.cos(psi), -c * np.sin(psi), np.full_like(t, G * np.cos(0.1))], axis=1)
    f = dv + np.cross(omega, v) - g
    imu = np.concatenate([f, omega], axis=1) * np.tile(signs, 2)
    windows = imu.reshape(epochs, window, 6)
    return windows, v[window - 1 :: window], np.ones(epochs, bool), np.full(epochs, 1.0)


@pytest.mark.parametrize("signs", [(1, 1, 1), (1, -1, 1)])
def test_the_axes_are_found_from_how_the_measured_dvl_vectors_change(signs):
    logs = [turning_logs(signs, seed=s) for s in range(2)]
    chosen, errors = choose_axes(logs, LevellingConfig())
    assert chosen == tuple(float(s) for s in signs)
    ranked = sorted(errors.values())
    assert ranked[1] > 3 * ranked[0]  # not a close call
    assert choose_axes(logs, LevellingConfig(axes=(1, 1, -1)))[0] == (1.0, 1.0, -1.0)  # given, never searched


def test_each_mission_takes_the_axes_its_fold_training_missions_choose():
    # Three missions that agree take their signs. Two that do not: each one's fold trains on the other alone, so
    # their choices differ and the dataset is refused, where a pooled choice would let one of them pick the signs
    # it is then scored with.
    mirrored = [turning_logs((1, -1, 1), seed=s) for s in range(3)]
    assert choose_axes(mirrored, LevellingConfig(), ["A", "B", "C"])[0] == (1.0, -1.0, 1.0)
    odd = [turning_logs((1, -1, 1), seed=0), turning_logs((1, 1, 1), seed=1)]
    with pytest.raises(ConfigError) as err:
        choose_axes(odd, LevellingConfig(), ["Trajectory1", "Trajectory2"])
    message = str(err.value)
    assert "dataset.levelling.axes" in message and "\n" not in message
    assert "without Trajectory1: +1 +1 +1" in message and "without Trajectory2: +1 -1 +1" in message
    # One mission is no fold: it chooses, and its pooled errors are what the summary prints.
    alone, errors = choose_axes(odd[1:], LevellingConfig())
    assert alone == (1.0, 1.0, 1.0) and min(errors, key=errors.get) == "+1 +1 +1"


def test_a_bad_levelling_key_is_named():
    with pytest.raises(ConfigError, match="dataset.levelling.tau_s must be > 0"):
        check_levelling(LevellingConfig(tau_s=0.0))
    with pytest.raises(ConfigError, match="dataset.levelling.axes must be"):
        check_levelling(LevellingConfig(axes=(1, 2, 1)))
    with pytest.raises(ConfigError, match="dataset.levelling.dvl_age_s must be >= 1"):
        check_levelling(LevellingConfig(dvl_age_s=0))
