"""The navigation EKF: perfect aiding tracks the GT position, the INS alone and an aided track are consistent
(NEES inside its chi-square bounds), a persistent forecast error is not taken for white noise, and the adaptive
filter widens a covariance its innovations show too narrow."""

import numpy as np
import pandas as pd
import pytest

from stbeamsnet.errors import InputError
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.frames import rotation_nb
from stbeamsnet.navigation.consistency import horizontal_nees, nees_bounds
from stbeamsnet.navigation.ekf import navigate
from stbeamsnet.navigation.outages import gt_track

PER = 10


def circle(K: int, L: int, speed: float = 2.0, rate: float = 0.02):
    """Return a vehicle turning at `rate` [rad/s] at constant body velocity: rotation (K, L, 3, 3), its body
    velocity (K, L, 3) and its exact position (K, L, 3) at the epochs 1..L s after the start (0 at t = 0)."""
    t = np.arange(1, L + 1, dtype=np.float64)
    yaw = rate * t
    rotation = np.broadcast_to(rotation_nb(0 * t, 0 * t, yaw), (K, L, 3, 3))
    v = np.broadcast_to([speed, 0.0, 0.0], (K, L, 3))
    north, east = speed / rate * np.sin(yaw), speed / rate * (1 - np.cos(yaw))
    return rotation, v, np.broadcast_to(np.stack([north, east, 0 * t], axis=1), (K, L, 3))


def still_imu(K: int, L: int) -> np.ndarray:
    """Return IMU intervals (K, L, PER, 9) that carry a body velocity unchanged."""
    return np.zeros((K, L, PER, 9))


def test_perfect_aiding_tracks_the_gt_position():
    K, L = 3, 60
    rotation, v, truth = circle(K, L)
    kf = KalmanFilter((1e-4,) * 3, (1e-3,) * 3, (1e-4,) * 3, (1.0, 1.0, 1.0), 0.1, PER)
    p, _, v_out, _ = navigate(
        kf, v[:, 0] + 0.3, np.full((K, 3), 0.1), still_imu(K, L), rotation, np.ones((K, L)), v, np.full((K, L, 3), 1e-8)
    )
    assert np.abs(v_out - v).max() < 1e-6
    # 120 m around an arc: only the first interval's Euler step and the trapezoid's chords are off.
    assert np.linalg.norm(p - truth, axis=2).max() < 0.05


def test_the_ins_alone_is_consistent_when_its_errors_follow_its_model():
    rng = np.random.default_rng(0)
    K, L = 4000, 30
    q, beta = 1e-3, 2e-4
    kf = KalmanFilter((1e-3,) * 3, (q,) * 3, (beta,) * 3, (1.0, 1.0, 1.0), 0.1, PER)
    rotation, v, truth = circle(K, L)
    var0 = np.full((K, 3), 4e-3)
    # The INS velocity's error: the start's, a random walk of q, and a constant of beta per interval.
    walk = np.cumsum(np.concatenate([np.zeros((K, 1, 3)), rng.normal(0, np.sqrt(q), (K, L - 1, 3))], axis=1), axis=1)
    constant = rng.normal(0, np.sqrt(beta), (K, 1, 3)) * np.arange(L)[None, :, None]
    error = rng.normal(0, np.sqrt(4e-3), (K, 1, 3)) + walk + constant
    imu = still_imu(K, L)
    imu[:, 1:, :, 6:9] = np.diff(error, axis=1)[:, :, None, :] / (PER * 0.1)  # the IMU carries the error along
    p, P, _, _ = navigate(kf, v[:, 0] + error[:, 0], var0, imu, rotation, np.ones((K, L)))
    nees = horizontal_nees(p - truth, P)
    # Modelled as a random walk of the same variance, the constant's correlation is off: within 25 % at the end.
    assert np.mean(nees[:, 9]) == pytest.approx(2.0, rel=0.25)
    assert np.mean(nees[:, -1]) == pytest.approx(2.0, rel=0.25)


def test_a_persistent_forecast_error_is_a_state_not_white_noise():
    rng = np.random.default_rng(1)
    K, L = 4000, 30
    kf = KalmanFilter((1e-3,) * 3, (4e-3,) * 3, (0.0,) * 3, (1.0, 1.0, 1.0), 0.1, PER)
    rotation, v, truth = circle(K, L)
    sigma = 0.05  # the forecast is off by one constant vector for the whole outage
    z = v + rng.normal(0, sigma, (K, 1, 3))
    z_var = np.full((K, L, 3), sigma**2)
    ins_error = np.cumsum(rng.normal(0, np.sqrt(4e-3), (K, L, 3)), axis=1)  # var0 = q, then q per interval
    imu = still_imu(K, L)
    imu[:, 1:, :, 6:9] = np.diff(ins_error, axis=1)[:, :, None, :] / (PER * 0.1)
    args = (kf, v[:, 0] + ins_error[:, 0], np.full((K, 3), 4e-3), imu, rotation, np.ones((K, L)), z, z_var)
    p, P, _, _ = navigate(*args)
    low, high = nees_bounds(K)
    assert low < np.mean(horizontal_nees(p - truth, P)[:, -1]) < high
    # Taken for white noise it is sure of what it does not know.
    p_white, P_white, _, _ = navigate(*args, white=True)
    assert np.mean(horizontal_nees(p_white - truth, P_white)[:, -1]) > 5


@pytest.mark.parametrize("factor", [1.0, 3.0])
def test_the_adaptive_filter_widens_what_its_innovations_show_too_narrow_and_leaves_its_estimate(factor):
    # The forecast's error is a random walk; the filter is told its growth, `factor` times too small a step.
    rng = np.random.default_rng(2)
    K, L, sigma = 4000, 30, 0.05
    kf = KalmanFilter((1e-3,) * 3, (4e-3,) * 3, (0.0,) * 3, (1.0, 1.0, 1.0), 0.1, PER)
    rotation, v, truth = circle(K, L)
    z = v + np.cumsum(rng.normal(0, factor * sigma, (K, L, 3)), axis=1)
    z_var = np.broadcast_to(sigma**2 * np.arange(1, L + 1)[None, :, None], (K, L, 3))
    ins_error = np.cumsum(rng.normal(0, np.sqrt(4e-3), (K, L, 3)), axis=1)
    imu = still_imu(K, L)
    imu[:, 1:, :, 6:9] = np.diff(ins_error, axis=1)[:, :, None, :] / (PER * 0.1)
    args = (kf, v[:, 0] + ins_error[:, 0], np.full((K, 3), 4e-3), imu, rotation, np.ones((K, L)), z, z_var)
    p, P, _, _ = navigate(*args)
    p_adaptive, P_adaptive, _, _ = navigate(*args, adaptive=True)
    assert np.array_equal(p, p_adaptive)  # only what it claims to know moves
    plain, adaptive = (np.mean(horizontal_nees(x - truth, c)[:, [9, -1]], axis=0) for x, c in ((p, P), (p, P_adaptive)))
    if factor == 1.0:  # told the truth: held at 1 or above, it is a little wider than it need be
        assert plain == pytest.approx([2.0, 2.0], rel=0.1)
        assert adaptive == pytest.approx([2.0, 2.0], rel=0.2) and (adaptive <= plain).all()
    else:
        assert (plain > 8).all() and (adaptive < 3.5).all()


def test_gt_latitude_and_longitude_are_read_the_way_the_gt_velocity_agrees_with(tmp_path):
    import pymap3d

    t = np.arange(60.0)
    v_ne = np.column_stack([-1.9 + 0.01 * t, -0.6 + 0.02 * np.sin(t / 9)])  # heading south-south-west
    n = np.concatenate([[0], np.cumsum((v_ne[1:, 0] + v_ne[:-1, 0]) / 2)])
    e = np.concatenate([[0], np.cumsum((v_ne[1:, 1] + v_ne[:-1, 1]) / 2)])
    lat, lon, alt = pymap3d.ned2geodetic(n, e, 0 * t, 0.5733, 0.6090, -20.0, deg=False)
    columns = {"t_s": t, "gt_vn": v_ne[:, 0], "gt_ve": v_ne[:, 1], "gt_alt": alt}
    path = tmp_path / "M1.parquet"
    for given_lat, given_lon, turned in ((lat, lon, False), (lon, lat, True)):  # the second as the Snapir logs
        pd.DataFrame({**columns, "gt_lat": given_lat, "gt_lon": given_lon}).to_parquet(path)
        _, lla, swapped = gt_track(path)
        assert swapped == turned and np.allclose(lla[:, :2], np.column_stack([lat, lon]), rtol=0, atol=1e-12)
    noisy = v_ne + np.random.default_rng(0).normal(0, 0.1, v_ne.shape)  # a velocity 0.1 m/s off still agrees
    pd.DataFrame({**columns, "gt_vn": noisy[:, 0], "gt_ve": noisy[:, 1], "gt_lat": lat, "gt_lon": lon}).to_parquet(path)
    assert not gt_track(path)[2]
    pd.DataFrame({**columns, "gt_vn": -v_ne[:, 1], "gt_ve": v_ne[:, 0], "gt_lat": lat, "gt_lon": lon}).to_parquet(path)
    with pytest.raises(InputError, match=r"M1.parquet: the GT position's steps disagree with the GT velocity either"):
        gt_track(path)


def test_a_mission_without_gt_position_is_refused(tmp_path):
    path = tmp_path / "M1.parquet"
    pd.DataFrame({"t_s": [0.0, 1.0], "gt_lat": [0.6, 0.6], "gt_alt": [0.0, 0.0]}).to_parquet(path)
    with pytest.raises(InputError, match=r"M1.parquet: no GT position \(gt_lon\): navigate needs it"):
        gt_track(path)
    pd.DataFrame({"t_s": [0.0, 1.0], "gt_lat": [0.6, np.nan], "gt_lon": [0.5, 0.5], "gt_alt": [0.0, 0.0]}).to_parquet(
        path
    )
    with pytest.raises(InputError, match=r"M1.parquet: row 1: GT position \[nan, 0.5, 0.0\] is not finite"):
        gt_track(path)
