"""The navigation filter through a DVL outage: an EKF of the position and the body velocity, x = [p_n, v_b].

It starts at the first missing epoch from the DVL-aided solution: the position where the last DVL epoch left it
(the GT position, the origin of the outage's local NED frame) and the INS/DVL Kalman filter's velocity and
variance (evaluation/kalman.py), its forecast over the first interval. At every later epoch of the outage:

- predict: the IMU carries v_b over the interval (KalmanFilter.propagate); its variance grows by the filter's
  own model, q + (2m - 1) beta at the m-th interval, so that m intervals add m q + m^2 beta;
- update, when aided: a method's forecast of v_b is a measurement z = v_b + b of it, whose error b is a state of
  its own (x = [p_n, v_b, b]): a forecast's error persists through an outage (MA's is the whole velocity change),
  so fed in as white noise at every step it would make the filter sure of what it does not know. b starts with
  the method's variance at the first step and grows as a random walk to its variance at each later one, so that
  its variance at every step is the method's own, calibrated on the validation missions;
- the position moves by the mean of C_nb v_b at the interval's two ends (the trapezoid), C_nb from the vehicle's
  attitude at each epoch; the previous epoch's velocity is a state too, so that the covariance follows the same
  step exactly.

Unaided, it is the INS alone: the Kalman filter's forecast, integrated. Everything runs on K outages at once.

`adaptive`: an aided filter's covariance is scaled, from each epoch on, by lambda = max(1, mean NIS / 3), the mean
over the outage's updates so far of the normalised innovation squared y^T S^-1 y (y = z - H x, 3 degrees of
freedom). Within an outage the forecast and the IMU's propagation disagree by more than the filter's model says
where that model is too sure, a turn the forecast misses, say; the covariance-matching check of an adaptive
Kalman filter (Mehra), held at 1 or above so that a forecast that agrees with the IMU, as the network's partly
does by construction, never makes the filter surer. It reads each outage's own updates up to the epoch, as the
vehicle would; the estimate is left as it was.
"""

from __future__ import annotations

import numpy as np

from stbeamsnet.evaluation.kalman import KalmanFilter


def navigate(
    kf: KalmanFilter,
    v0: np.ndarray,
    var0: np.ndarray,
    imu: np.ndarray,
    rotation: np.ndarray,
    dt_s: np.ndarray,
    z: np.ndarray | None = None,
    z_var: np.ndarray | None = None,
    white: bool = False,
    adaptive: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Return the position p (K, L, 3) [m, NED from the outage's start], its covariance (K, L, 3, 3), the velocity
    (K, L, 3) and its variance (K, L, 3) at each of L epochs of K outages.

    v0, var0 (K, 3): the velocity and its variance at the first missing epoch; imu (K, L, per, C >= 9): each
    epoch's interval of IMU samples; rotation (K, L, 3, 3): C_nb at each epoch; dt_s (K, L): each interval; z,
    z_var (K, L, 3): the aiding velocity and its variance at each epoch, or None for the INS alone; `white`: the
    aiding errors are independent from epoch to epoch (a measured DVL), with no state of their own; `adaptive`: the
    aided covariance scaled by its innovations' mean NIS over 3, at least 1 (module docstring).
    """
    K, L = dt_s.shape
    n = 9 if z is None or white else 12  # p, v, the previous epoch's v (the trapezoid's), b when aided
    x = np.zeros((K, n))
    x[:, 3:6] = v0
    P = np.zeros((K, n, n))
    P[:, 3:6, 3:6] = np.eye(3) * var0[:, :, None]
    q, beta = np.asarray(kf.q), np.asarray(kf.beta)
    H = np.zeros((3, n))
    H[:, 3:6] = np.eye(3)
    if n == 12:
        H[:, 9:] = np.eye(3)  # z = v + b
    out = np.zeros((K, L, 3)), np.zeros((K, L, 3, 3)), np.zeros((K, L, 3)), np.zeros((K, L, 3))
    copy = np.tile(np.eye(n), (K, 1, 1))
    copy[:, 6:9, 6:9] = 0
    copy[:, 6:9, 3:6] = np.eye(3)  # v_prev := v
    nis = np.zeros(K)  # the sum of the outage's normalised innovations squared so far
    for j in range(L):
        x = np.einsum("kij,kj->ki", copy, x)
        P = copy @ P @ copy.transpose(0, 2, 1)
        if j > 0:
            x[:, 3:6] = kf.propagate(x[:, 3:6], imu[:, j])
            P[:, 3:6, 3:6] += np.eye(3) * (q + (2 * (j + 1) - 1) * beta)
        if z is not None:
            if white:
                S = H @ P @ H.T + np.eye(3) * z_var[:, j, :, None]
            else:
                grow = z_var[:, j] if j == 0 else np.maximum(z_var[:, j] - z_var[:, j - 1], 0.0)
                P[:, 9:, 9:] += np.eye(3) * grow[:, :, None]
                S = H @ P @ H.T + np.eye(3) * 1e-12  # the forecast's error is all in b
            y = z[:, j] - x @ H.T  # the innovation
            nis += np.einsum("ki,ki->k", y, np.linalg.solve(S, y[..., None])[..., 0])
            gain = np.linalg.solve(S, H @ P).transpose(0, 2, 1)  # (K, n, 3): P H^T S^-1, S symmetric
            x = x + np.einsum("kij,kj->ki", gain, y)
            P = P - gain @ (H @ P)
            P = (P + P.transpose(0, 2, 1)) / 2  # keep it symmetric against rounding
        # p += dt/2 (C_{j-1} v_{j-1} + C_j v_j); the first interval's start is unknown: dt C_0 v_0.
        G = np.tile(np.eye(n), (K, 1, 1))
        now = rotation[:, j] * dt_s[:, j, None, None]
        if j == 0:
            G[:, :3, 3:6] = now
        else:
            G[:, :3, 3:6] = now / 2
            G[:, :3, 6:9] = rotation[:, j - 1] * dt_s[:, j, None, None] / 2
        x = np.einsum("kij,kj->ki", G, x)
        P = G @ P @ G.transpose(0, 2, 1)
        lam = np.maximum(nis / (3 * (j + 1)), 1.0) if adaptive and z is not None else np.ones(K)
        out[0][:, j], out[1][:, j] = x[:, :3], P[:, :3, :3] * lam[:, None, None]
        out[2][:, j], out[3][:, j] = x[:, 3:6], np.diagonal(P[:, 3:6, 3:6], axis1=1, axis2=2) * lam[:, None]
    return out
