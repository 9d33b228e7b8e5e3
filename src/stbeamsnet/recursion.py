"""Recursive forecasts through an outage of several DVL epochs, shared by training (its rollouts) and scoring.

At step j of an outage (0 at the first missing epoch) a method sees that interval's IMU window and, as its n
past vectors, the measured ones before the outage followed by its own forecasts of steps < j. Training feeds the
network such past vectors (model/batches.py) and the horizon evaluation scores them (evaluation/horizon.py).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

Forecaster = Callable[[dict[str, np.ndarray]], np.ndarray]  # evaluation/baselines.py says what a batch holds


def outage_steps(mission: np.ndarray, epoch: np.ndarray) -> np.ndarray:
    """Return each sample's step in its run of consecutive epochs of one mission (0 at the run's first)."""
    n = len(epoch)
    starts = np.ones(n, dtype=bool)
    starts[1:] = (np.asarray(mission)[1:] != np.asarray(mission)[:-1]) | (np.diff(epoch) != 1)
    first = np.maximum.accumulate(np.where(starts, np.arange(n), 0))
    return np.arange(n) - first


def recursive_forecast(forecaster: Forecaster, imu: np.ndarray, dvl_past: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Return forecasts (N, 3): step 0 from its own past vectors, step j > 0 from step j-1's shifted by its forecast.

    A sample at step j > 0 must follow the sample at step j-1 of its outage; its own dvl_past (measured
    vectors the outage removed) is never read. The forecaster gets each step's rows as a batch.
    """
    return recursion(forecaster, imu, dvl_past, step)[0]


def recursion(
    forecaster: Forecaster, imu: np.ndarray, dvl_past: np.ndarray, step: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Return recursive_forecast's forecasts (N, 3) and the past vectors (N, n, 3) each one was made from."""
    history = np.array(dvl_past, dtype=np.float64)  # a copy: the recursion overwrites it
    out = np.zeros((len(step), 3))
    for j in range(int(step.max()) + 1 if len(step) else 0):
        rows = np.flatnonzero(step == j)
        if j > 0:
            history[rows] = np.concatenate([history[rows - 1, 1:], out[rows - 1, None]], axis=1)
        out[rows] = forecaster({"imu": imu[rows], "dvl_past": history[rows], "row": rows, "step": step[rows]})
    return out, history
