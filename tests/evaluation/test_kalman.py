"""The INS/DVL Kalman filter: its covariance covers its error, its fit recovers the propagation error's growth,
and through an outage it carries its own forecast with the IMU."""

import numpy as np
import pytest

from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.evaluation.kalman import KalmanFilter, fit_kalman, measurement_variance
from stbeamsnet.recursion import recursion

PER, PERIOD = 10, 0.1  # IMU samples per DVL interval, their period: 1 s intervals
AXES = (1.0, -1.0, 1.0)


def carry(v, acc, omega):
    """Return v (N, 3) carried over one interval by the filter's own discrete model, acc and omega (N, 3) in the
    DVL's axes."""
    return v + acc * PER * PERIOD - np.cross(omega * PER * PERIOD, v)


def windows(acc, omega, intervals):
    """Return IMU windows (N, intervals * PER, 9): gyro in the IMU's axes (AXES), levelled acceleration acc."""
    imu = np.zeros((len(acc), intervals * PER, 9))
    imu[:, :, 3:6] = (omega * np.asarray(AXES))[:, None]
    imu[:, :, 6:9] = acc[:, None]
    return imu


def test_the_filter_covers_the_true_velocity_at_two_sigma():
    rng = np.random.default_rng(0)
    N, n = 40000, 3
    r = measurement_variance(NoiseConfig())
    q = r / 2  # a random walk as large as the noise: the filter's weights are not the plain mean's
    kf = KalmanFilter(tuple(r), tuple(q), (0.0,) * 3, AXES, PERIOD, PER)
    acc, omega = rng.normal(0, 0.05, (N, 3)), rng.normal(0, 0.02, (N, 3))
    v = [rng.normal(0, 1, (N, 3)) + [1.5, 0, 0]]
    for _ in range(n):
        v.append(carry(v[-1], acc, omega) + rng.normal(0, np.sqrt(q), (N, 3)))
    measured = np.stack(v[:n], axis=1) + rng.normal(0, np.sqrt(r), (N, n, 3))
    batch = {"imu": windows(acc, omega, 4), "dvl_past": measured}
    error = kf(batch) - v[n]
    z = error / np.sqrt(kf.variance(batch))
    covered = np.mean(np.abs(z) <= 2, axis=0)
    assert np.all(np.abs(covered - 0.9545) < 0.006), covered
    assert np.allclose(np.mean(z**2, axis=0), 1, atol=0.03)
    # Filtering beats the mean of the raw vectors here, whose drift it ignores.
    assert np.mean(error**2) < np.mean((measured.mean(axis=1) - v[n]) ** 2)


def test_a_long_outage_carries_the_filters_own_forecast():
    rng = np.random.default_rng(1)
    N, n, H = 5, 3, 6
    acc, omega = rng.normal(0, 0.05, (N, 3)), rng.normal(0, 0.05, (N, 3))
    v = [np.tile([1.8, 0.1, 0.0], (N, 1))]
    for _ in range(n + H - 1):
        v.append(carry(v[-1], acc, omega))
    kf = KalmanFilter((1e-3,) * 3, (1e-4,) * 3, (1e-5,) * 3, AXES, PERIOD, PER)
    # One outage of H steps per row: step j's row follows step j-1's.
    imu = np.repeat(windows(acc, omega, 4), H, axis=0)
    past = np.repeat(np.stack(v[:n], axis=1), H, axis=0)
    step = np.tile(np.arange(H), N)
    out, history = recursion(kf, imu, past, step)
    truth = np.stack(v[n:], axis=1).reshape(-1, 3)
    assert np.allclose(out, truth, atol=1e-12)
    variance = kf.variance({"dvl_past": history, "step": step})
    m = step + 1.0
    assert np.allclose(variance - variance[step == 0][0], ((m - 1) * 1e-4 + (m**2 - 1) * 1e-5)[:, None])


def mission(name: str, bias: float, T: int, rng) -> dict:
    """Return the samples of one mission whose levelled acceleration is off by `bias` [m/s^2] on every axis."""
    acc = rng.normal(0, 0.03, (T, 3))
    v = np.zeros((T, 3))
    v[0] = [1.5, 0, 0]
    for k in range(1, T):
        v[k] = v[k - 1] + acc[k] * PER * PERIOD  # interval k's acceleration carries v_{k-1} to v_k
    rows = np.arange(3, T)
    imu = windows(acc[rows] + bias, np.zeros((len(rows), 3)), 1)
    past = np.stack([v[rows - 3], v[rows - 2], v[rows - 1]], axis=1)
    return {
        "imu": imu,
        "dvl_past": past,
        "dvl_past_clean": past,
        "target": v[rows],
        "mission": np.full(len(rows), name),
        "epoch": rows,
    }


def test_the_fit_recovers_a_constant_error_as_beta():
    rng = np.random.default_rng(2)
    parts = [mission("M1", 0.01, 400, rng), mission("M2", -0.02, 400, rng)]
    samples = {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    kf = fit_kalman(samples, NoiseConfig(), AXES, PER, 20, PERIOD)
    # Carried m intervals of 1 s, the error is m * bias: beta is the mean squared bias, q nothing.
    assert kf.beta == pytest.approx(((0.01**2 + 0.02**2) / 2,) * 3, rel=1e-6)
    assert max(kf.q) < 1e-9
    assert kf.r == pytest.approx(tuple(measurement_variance(NoiseConfig())))


def test_the_fit_without_an_outage_long_enough_keeps_a_zero_process_noise():
    rng = np.random.default_rng(3)
    kf = fit_kalman(mission("M1", 0.01, 10, rng), NoiseConfig(), AXES, PER, 30, PERIOD)
    assert kf.q == (0.0,) * 3 and kf.beta == (0.0,) * 3
