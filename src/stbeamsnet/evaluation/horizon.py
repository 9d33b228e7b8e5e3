"""Complete outages of several epochs: recursive forecasts, the noise-floor oracle, what the error costs.

During an outage of H consecutive DVL epochs the IMU keeps arriving and the DVL does not. At step j
(0 at the first missing epoch) a method sees that interval's IMU window and, as its n past vectors,
the measured ones before the outage followed by its own forecasts of steps < j: it forecasts
recursively. One missing epoch (the paper's case) is step 0 alone, the one-shot forecast.

The oracle knows the true velocity change from each of the n measured epochs before the outage to
the target, moves each noisy vector by it and averages them. Its error is the mean of the n
measurement errors alone, whatever the motion and the horizon: a floor that no forecaster from those
inputs beats by much.

The horizon evaluation (train stage, every test mission) cuts outages of `max_s` epochs starting every
max_s + n epochs, so each one follows n measured epochs; `horizon_metrics` turns their forecasts into
speed RMSE, the along-track distance error (the integral of the speed error) and, where the attitude is
exact (simulated missions), the horizontal position error in the navigation frame, per step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pandas as pd

from stbeamsnet.errors import ConfigError
from stbeamsnet.frames import rotation_nb
from stbeamsnet.names import columns, methods_of, true_columns
from stbeamsnet.recursion import Forecaster, outage_steps


@dataclass(frozen=True)
class HorizonConfig:
    max_s: int = 60  # outage length of the horizon evaluation [DVL epochs, s at 1 Hz]


def check_horizon(cfg: HorizonConfig) -> None:
    """Raise ConfigError when the horizon evaluation has no step to score."""
    if cfg.max_s < 1:
        raise ConfigError(f"horizon.max_s must be >= 1, got {cfg.max_s}")


def oracle(samples: dict[str, np.ndarray], step: np.ndarray) -> Forecaster:
    """Return the oracle of the scored samples: row i -> its target + the mean measurement error of the n
    vectors measured before its outage. It reads the truth by row, so only the scoring builds it."""
    start = np.arange(len(step)) - step
    error = (
        np.asarray(samples["dvl_past"], np.float64)[start] - np.asarray(samples["dvl_past_clean"], np.float64)[start]
    ).mean(axis=1)
    forecast = np.asarray(samples["target"], np.float64) + error
    return lambda batch: forecast[batch["row"]]


def long_outages(samples: dict[str, np.ndarray], max_s: int) -> dict[str, np.ndarray]:
    """Return the samples of one mission's outages of max_s epochs, one starting every max_s + n epochs.

    Only whole outages of consecutive epochs: a mission shorter than max_s gives none, and a run of
    samples broken by dropped windows (invalid DVL epochs) starts the count again after the gap.
    Adds `outage` (its number) and `step`.
    """
    n_past = samples["dvl_past"].shape[1]
    first = np.flatnonzero(outage_steps(samples["mission"], samples["epoch"]) == 0)  # each run's first sample
    ends = [*first[1:], len(samples["target"])]
    starts = np.concatenate(
        [np.arange(a, b - max_s + 1, max_s + n_past) for a, b in zip(first, ends)] or [np.zeros(0, dtype=int)]
    ).astype(int)
    rows = (starts[:, None] + np.arange(max_s)[None, :]).ravel()
    out = {name: values[rows] for name, values in samples.items()}
    out["outage"] = np.repeat(np.arange(len(starts)), max_s)
    out["step"] = np.tile(np.arange(max_s), len(starts))
    return out


def outage_keys(table: pd.DataFrame) -> np.ndarray:
    """Return one key per row naming its outage: mission/outage number, and its noise draw and training seed
    when the table has them."""
    key = table["mission"].astype(str) + "/" + table["outage"].astype(str)
    for extra in ("draw", "seed"):
        if extra in table:
            key = key + "/" + table[extra].astype(str)
    return key.to_numpy()


def _per_outage_cumsum(values: np.ndarray, outage_key: np.ndarray) -> np.ndarray:
    """Return the running sum of `values` (N, ...) restarted at every new outage (rows in outage order)."""
    total = np.cumsum(values, axis=0)
    starts = np.ones(len(outage_key), dtype=bool)
    starts[1:] = outage_key[1:] != outage_key[:-1]
    first = np.maximum.accumulate(np.where(starts, np.arange(len(outage_key)), 0))
    return total - total[first] + values[first]


def horizon_errors(table: pd.DataFrame, nav_frame: bool) -> dict[str, dict[str, np.ndarray]]:
    """Return per method, per row: speed error [m/s], along-track distance error since the outage began [m],
    and with `nav_frame` the horizontal position error [m] (body-frame errors rotated by the GT attitude)."""
    key = outage_keys(table)
    v_true = table[true_columns()].to_numpy()
    dt = table["dt_s"].to_numpy()
    rotation = rotation_nb(*(table[c].to_numpy() for c in ("gt_roll", "gt_pitch", "gt_yaw"))) if nav_frame else None
    out = {}
    for m in methods_of(table):
        v = table[columns(m)].to_numpy()
        e_speed = np.linalg.norm(v, axis=1) - np.linalg.norm(v_true, axis=1)
        errors = {"speed": e_speed, "distance": _per_outage_cumsum(e_speed * dt, key)}
        if nav_frame:
            drift = _per_outage_cumsum(np.einsum("nij,nj->ni", rotation, v - v_true) * dt[:, None], key)
            errors["position"] = np.linalg.norm(drift[:, :2], axis=1)  # north, east
        out[m] = errors
    return out


def _rms_by_step(values: np.ndarray, step: np.ndarray, steps: np.ndarray) -> list[float]:
    return [float(np.sqrt(np.mean(values[step == s] ** 2))) for s in steps]


def horizon_metrics(table: pd.DataFrame, nav_frame: bool) -> dict:
    """Return, per horizon step (1-based), every method's speed RMSE [m/s], RMS along-track distance error [m]
    and, with `nav_frame`, RMS horizontal position error [m], over the outages of a forecast table."""
    step = table["step"].to_numpy()
    steps = np.unique(step)
    elapsed = _per_outage_cumsum(table["dt_s"].to_numpy(), outage_keys(table))
    out = {
        "steps": [int(s) for s in steps],
        "outages": len(set(outage_keys(table[["mission", "outage"]])[step == 1])),
        "elapsed_s": [float(np.mean(elapsed[step == s])) for s in steps],
    }
    names = {"speed": "rmse", "distance": "distance_rms_m", "position": "position_rms_m"}
    out["methods"] = {
        m: {names[k]: _rms_by_step(v, step, steps) for k, v in errors.items()}
        for m, errors in horizon_errors(table, nav_frame).items()
    }
    return out
