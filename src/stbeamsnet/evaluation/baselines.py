"""Model-free velocity forecasters for a complete DVL outage, behind the one forecaster signature.

    f(batch) -> (N, 3) forecast body velocity [m/s]

`batch` holds the rows to forecast: "imu" (N, L, C >= 6), the L IMU samples up to the missing DVL epoch;
"dvl_past" (N, n, 3), oldest first, the n DVL vectors the method sees (the measured ones, then its
own forecasts during a long outage); "row" (N,), the rows' indices in the scored samples; "step" (N,),
each row's step in its outage (0 at the first missing epoch). The network (evaluation.forecasts), the
Kalman filter (evaluation.kalman) and the noise-floor oracle (evaluation.horizon) are forecasters of the
same form. To add one, decorate a function with @baseline("name"): it joins BASELINES, which the train
stage runs and the report compares, under that name.
"""

from collections.abc import Callable

import numpy as np

from stbeamsnet.recursion import Forecaster

BASELINES: dict[str, Forecaster] = {}


def baseline(name: str) -> Callable[[Forecaster], Forecaster]:
    """Returns a decorator that registers a forecaster in BASELINES under `name`."""

    def register(f: Forecaster) -> Forecaster:
        if name in BASELINES:
            raise ValueError(f"baseline {name!r} is already registered")

        def checked(batch: dict[str, np.ndarray]) -> np.ndarray:
            dvl_past = np.asarray(batch["dvl_past"], dtype=np.float64)
            if dvl_past.ndim != 3 or dvl_past.shape[1] < 1 or dvl_past.shape[2] != 3:
                raise ValueError(f"dvl_past must be (N, n >= 1, 3), got {dvl_past.shape}")
            imu = np.asarray(batch["imu"], dtype=np.float64)
            if imu.ndim != 3 or imu.shape[0] != dvl_past.shape[0] or imu.shape[2] < 6:
                raise ValueError(f"imu must be (N={dvl_past.shape[0]}, L, C >= 6), got {imu.shape}")
            return f({**batch, "imu": imu, "dvl_past": dvl_past})

        checked.__name__, checked.__doc__ = f.__name__, f.__doc__
        BASELINES[name] = checked
        return checked

    return register


@baseline("ma")
def moving_average(batch):
    """Returns the mean of the n past DVL vectors: the paper's moving average (n = 3)."""
    return batch["dvl_past"].mean(axis=1)


@baseline("last")
def last_value(batch):
    """Returns the last measured DVL vector (zero-order hold)."""
    return batch["dvl_past"][:, -1].copy()


@baseline("linear")
def linear_trend(batch):
    """Returns the least-squares line through the n past vectors, evaluated one period on.

    A least-squares line rather than extrapolating the last two: for n = 3 the forecast is
    (4 v_n + v_(n-1) - 2 v_(n-2)) / 3, whose white-noise variance is 21/9 of one sample's
    against 5 for 2 v_n - v_(n-1). With n = 2 the two coincide; with n = 1 it is `last`.
    """
    dvl_past = batch["dvl_past"]
    n = dvl_past.shape[1]
    if n == 1:
        return dvl_past[:, 0].copy()
    t = np.arange(n) - (n - 1) / 2  # centred epochs, so slope and mean decouple
    slope = np.einsum("t,ntc->nc", t, dvl_past) / (t @ t)
    return dvl_past.mean(axis=1) + slope * (n - (n - 1) / 2)
