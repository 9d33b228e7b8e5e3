"""The INS/DVL Kalman filter: the model-based baseline `kf`, the filter an AUV already runs.

State: the body velocity v (3,). Between DVL epochs the IMU propagates it,

    dv/dt = a - omega x v,    a = f + g_b (the levelled acceleration, data/levelling.py),

with g_b the gravity of the attitude the vehicle estimates itself from its IMU (the levelling filter: no GT
attitude, no future sample), omega the gyro in the DVL's axes and v held at its value at the interval's start
in the transport term, as the carried vectors are (model/reckoning.py). Every measured DVL epoch updates it with
the unit under test's least-squares covariance R = sigma^2 (H^T H)^-1. Its prior at an outage epoch is its
forecast; in a long outage it propagates with the IMU alone, its own previous forecast as the state.

The error of m intervals of pure propagation has the variance m q + m^2 beta per axis: q of the white
accelerometer and transport error (a random walk of v), beta of what stays constant over an outage (the
levelling filter's gravity error, a slowly moving bias). Both are fitted on the fold's fit missions alone
(`fit_kalman`), from their clean vectors carried 1..max_s intervals, by non-negative least squares.

Kept diagonal: the axes couple through omega x v only, a rotation of under 0.1 rad per interval here, so the
covariance's rotation is left out and each axis is filtered on its own.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, replace

import numpy as np

from stbeamsnet.data.beams import NoiseConfig, beam_matrix


@dataclass(frozen=True)
class KalmanFilter:
    r: tuple[float, ...]  # (3,) measurement variance per axis [m^2/s^2]: sigma^2 diag((H^T H)^-1)
    q: tuple[float, ...]  # (3,) random-walk variance per propagated interval [m^2/s^2]
    beta: tuple[float, ...]  # (3,) the constant error's variance per interval squared [m^2/s^2]
    axes: tuple[float, ...]  # the IMU axes' signs against the DVL's (the split's)
    period_s: float  # IMU sample period
    per: int  # IMU samples per DVL interval

    def as_dict(self) -> dict:
        """Return the constants as JSON-ready lists."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}

    @classmethod
    def from_dict(cls, constants: dict) -> KalmanFilter:
        """Return the filter of `as_dict`'s constants (a run's validation scores keep them under "kf")."""
        return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in constants.items()})

    def propagate(self, v: np.ndarray, interval: np.ndarray) -> np.ndarray:
        """Return v (N, 3) carried over one DVL interval of IMU samples (N, per, C >= 9)."""
        a = interval[:, :, 6:9].sum(axis=1) * self.period_s
        turned = (interval[:, :, 3:6] * np.asarray(self.axes)).sum(axis=1) * self.period_s
        return v + a - np.cross(turned, v)

    def fused_variance(self, n: int) -> np.ndarray:
        """Return the variance (3,) after updating on n measured vectors, one interval apart."""
        r, step = np.asarray(self.r), np.asarray(self.q) + np.asarray(self.beta)
        p = r.copy()
        for _ in range(n - 1):
            p = p + step
            p = p * r / (p + r)
        return p

    def variance(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """Return the forecast's variance (N, 3) at each row's outage step (batch["step"], 0 if absent)."""
        m = np.asarray(batch.get("step", np.zeros(len(batch["dvl_past"]))), dtype=np.float64)[:, None] + 1
        fused = self.fused_variance(np.asarray(batch["dvl_past"]).shape[1])
        return fused + m * np.asarray(self.q) + m**2 * np.asarray(self.beta)

    def __call__(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """Return the forecast (N, 3): step 0 filters the n measured vectors, a later step carries the last
        forecast (dvl_past's newest) over its interval."""
        imu = np.asarray(batch["imu"], dtype=np.float64)
        past = np.asarray(batch["dvl_past"], dtype=np.float64)
        N, n = past.shape[:2]
        intervals = imu.reshape(N, -1, self.per, imu.shape[2])  # (N, I, per, C), oldest first
        I = intervals.shape[1]
        step = np.asarray(batch.get("step", np.zeros(N)))
        out = self.propagate(past[:, -1], intervals[:, -1])  # a later step: the state is its own forecast
        first = step == 0
        if first.any():
            x, p = past[first, 0], np.asarray(self.r).copy()
            r, grow = np.asarray(self.r), np.asarray(self.q) + np.asarray(self.beta)
            for i in range(1, n):
                j = I - n + i - 1  # the interval after vector i - 1; before the window: held, as a random walk
                if j >= 0:
                    x = self.propagate(x, intervals[first, j])
                p = p + grow
                gain = p / (p + r)
                x = x + gain * (past[first, i] - x)
                p = (1 - gain) * p
            out[first] = self.propagate(x, intervals[first, -1])
        return out


def measurement_variance(noise: NoiseConfig) -> np.ndarray:
    """Return the unit under test's velocity variance per axis (3,): sigma^2 diag((H^T H)^-1)."""
    H = beam_matrix(noise.theta_deg)
    return noise.std_mps**2 * np.diag(np.linalg.inv(H.T @ H))


def fit_kalman(
    samples: dict[str, np.ndarray], noise: NoiseConfig, axes, per: int, max_s: int, period_s: float
) -> KalmanFilter:
    """Return the filter whose q and beta fit the propagation errors of the fit missions' samples (all epochs of
    the fold's fit missions, consecutive): each clean vector before an outage of max_s epochs, one starting every
    max_s + n epochs, carried through it and compared with the clean vector of each step."""
    from scipy.optimize import nnls

    from stbeamsnet.evaluation.horizon import long_outages

    base = KalmanFilter(tuple(measurement_variance(noise)), (0.0,) * 3, (0.0,) * 3, tuple(axes), period_s, per)
    long = long_outages(samples, max_s)
    if len(long["step"]) == 0:
        return base
    imu = np.asarray(long["imu"], np.float64)
    imu = imu.reshape(len(imu), -1, per, imu.shape[2])[:, -1]
    v = np.asarray(long["dvl_past_clean"], np.float64)[:, -1]
    carried = np.zeros_like(v)
    for j in range(max_s):
        rows = np.flatnonzero(long["step"] == j)
        start = v[rows] if j == 0 else carried[rows - 1]
        carried[rows] = base.propagate(start, imu[rows])
    error = carried - np.asarray(long["target"], np.float64)
    m = np.arange(1, max_s + 1, dtype=np.float64)
    mse = np.stack([np.mean(error[long["step"] == j] ** 2, axis=0) for j in range(max_s)])  # (max_s, 3)
    design = np.stack([m, m**2], axis=1)
    fitted = [nnls(design, mse[:, axis])[0] for axis in range(3)]
    return replace(base, q=tuple(float(f[0]) for f in fitted), beta=tuple(float(f[1]) for f in fitted))
