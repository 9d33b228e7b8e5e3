"""Model-free velocity forecasters for a complete DVL outage, all behind one signature.

    f(dvl_past (N, n, 3) oldest first, imu (N, L, 6), dt_s) -> (N, 3) forecast body velocity

dvl_past holds the n measured DVL velocity vectors before the outage epoch; imu the L IMU
samples since the last of them; dt_s the DVL period [s]: the spacing of the past vectors and
the time from the last one to the forecast epoch (so the IMU interval is dt_s / L). A
forecaster may ignore any argument. To add one, decorate a function with @baseline("name"):
it joins BASELINES, which the train stage runs and the report compares, under that name.
"""

from typing import Callable

import numpy as np

Baseline = Callable[[np.ndarray, np.ndarray, float], np.ndarray]
BASELINES: dict[str, Baseline] = {}


def baseline(name: str) -> Callable[[Baseline], Baseline]:
    """Returns a decorator that registers a forecaster in BASELINES under `name`."""

    def register(f: Baseline) -> Baseline:
        if name in BASELINES:
            raise ValueError(f"baseline {name!r} is already registered")

        def checked(dvl_past: np.ndarray, imu: np.ndarray, dt_s: float) -> np.ndarray:
            dvl_past = np.asarray(dvl_past, dtype=np.float64)
            if dvl_past.ndim != 3 or dvl_past.shape[1] < 1 or dvl_past.shape[2] != 3:
                raise ValueError(f"dvl_past must be (N, n >= 1, 3), got {dvl_past.shape}")
            imu = np.asarray(imu, dtype=np.float64)
            if imu.ndim != 3 or imu.shape[0] != dvl_past.shape[0] or imu.shape[2] != 6:
                raise ValueError(f"imu must be (N={dvl_past.shape[0]}, L, 6), got {imu.shape}")
            return f(dvl_past, imu, dt_s)

        checked.__name__, checked.__doc__ = f.__name__, f.__doc__
        BASELINES[name] = checked
        return checked

    return register


@baseline("ma")
def moving_average(dvl_past, imu, dt_s):
    """Returns the mean of the n past DVL vectors: the paper's moving average (n = 3)."""
    return dvl_past.mean(axis=1)


@baseline("last")
def last_value(dvl_past, imu, dt_s):
    """Returns the last measured DVL vector (zero-order hold)."""
    return dvl_past[:, -1].copy()


@baseline("linear")
def linear_trend(dvl_past, imu, dt_s):
    """Returns the least-squares line through the n past vectors, evaluated one period on.

    A least-squares line rather than extrapolating the last two: for n = 3 the forecast is
    (4 v_n + v_(n-1) - 2 v_(n-2)) / 3, whose white-noise variance is 21/9 of one sample's
    against 5 for 2 v_n - v_(n-1). With n = 2 the two coincide; with n = 1 it is `last`.
    """
    n = dvl_past.shape[1]
    if n == 1:
        return dvl_past[:, 0].copy()
    t = np.arange(n) - (n - 1) / 2  # centred epochs, so slope and mean decouple
    slope = np.einsum("t,ntc->nc", t, dvl_past) / (t @ t)
    return dvl_past.mean(axis=1) + slope * (n - (n - 1) / 2)
