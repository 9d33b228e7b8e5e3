"""MA + turn: the moving average with the sway and heave that the change of the vehicle's turn rates implies.

An AUV in a turn side-slips: its lateral velocity follows its yaw rate (DVL Y against GYRO Z: -3.3 m on the real
Snapir logs, the calibration's `dvl_y_per_gyro_z_m`), and its vertical velocity its pitch rate. MA holds the mean
of the n past vectors, so every turn begun since costs it the whole sway. This forecaster adds

    sway_m (r - r_past) on y,    heave_m (q - q_past) on z,

r and q the mean GYRO Z and GYRO Y over the newest DVL interval, r_past and q_past over the n intervals before it
(those of the n past vectors; as many as the window holds, up to n), the two slopes least squares on every epoch
of the fold's fit missions. Through a long outage it recurses as every method does: its past vectors are its own
forecasts, so the corrections add up to the sway of the turn since the outage began. It reads the configured
model's IMU window (train.imu_intervals = 4: the newest interval and the 3 of the past vectors) and needs two
intervals at least: the paper setup's one-interval window has no MA-turn.

Kept by validation as the second partner of ST-BeamsNet's combination (evaluation/combination.py): on the nine
folds' validation missions' 60 s outages its combination has the lower error of the velocity vector and the
higher error of the speed, on the real logs and on the simulator (docs/verdict.md).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

GYRO = slice(3, 6)  # the dataset's IMU channels: acc x, y, z, gyro x, y, z, then the levelled acceleration


@dataclass(frozen=True)
class TurnModel:
    sway_m: float  # the lateral velocity's change per change of yaw rate (DVL Y on GYRO Z) [m/s per rad/s]
    heave_m: float  # the vertical velocity's change per change of pitch rate (DVL Z on GYRO Y) [m/s per rad/s]
    per: int  # IMU samples per DVL interval

    def __call__(self, batch: dict[str, np.ndarray]) -> np.ndarray:
        """Return the forecasts (N, 3): MA of the past vectors with the turn's sway and heave added."""
        past = np.asarray(batch["dvl_past"], np.float64)
        change = rate_change(np.asarray(batch["imu"], np.float64), self.per, past.shape[1])
        out = past.mean(axis=1)
        out[:, 1] += self.sway_m * change[:, 2]
        out[:, 2] += self.heave_m * change[:, 1]
        return out

    def as_dict(self) -> dict:
        """Return the fitted constants, JSON-ready (a run's validation scores keep them under "ma_turn")."""
        return asdict(self)

    @classmethod
    def from_dict(cls, constants: dict) -> TurnModel:
        """Return the model of `as_dict`'s constants."""
        return cls(**constants)


def rate_change(imu: np.ndarray, per: int, n: int) -> np.ndarray:
    """Return the mean gyro (N, 3) [rad/s] of the newest interval of IMU windows (N, L, C) less that of the up to
    n intervals before it; raise ValueError on a window of fewer than two intervals."""
    older = min(n, imu.shape[1] // per - 1)
    if older < 1:
        raise ValueError(f"MA-turn needs two intervals of {per} IMU samples at least, got windows of {imu.shape[1]}")
    newest = imu[:, -per:, GYRO].mean(axis=1)
    return newest - imu[:, -(older + 1) * per : -per, GYRO].mean(axis=1)


def can_fit(imu_len: int, per: int) -> bool:
    """Return whether IMU windows of imu_len samples hold the two intervals MA-turn needs."""
    return imu_len >= 2 * per


def fit_turn(fit: dict[str, np.ndarray], per: int) -> TurnModel:
    """Return the model whose slopes fit the fit samples' velocity change since MA best (least squares, no
    intercept: no turn, no change)."""
    past = np.asarray(fit["dvl_past"], np.float64)
    change = rate_change(np.asarray(fit["imu"], np.float64), per, past.shape[1])
    dv = np.asarray(fit["target"], np.float64) - past.mean(axis=1)

    def slope(y: np.ndarray, x: np.ndarray) -> float:
        return float(np.sum(x * y) / np.sum(x * x)) if np.sum(x * x) > 0 else 0.0

    return TurnModel(sway_m=slope(dv[:, 1], change[:, 2]), heave_m=slope(dv[:, 2], change[:, 1]), per=per)
