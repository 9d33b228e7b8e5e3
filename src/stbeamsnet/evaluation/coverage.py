"""Forecast uncertainty: its calibration on the validation missions and its scores on the test ones.

A method that gives a standard deviation (names.std_columns) gives one per axis and row, before calibration
(forecasts.method_runs). Calibration is a variance scale per outage step and axis, the mean of (e / sigma)^2
over the fold's validation missions' long outages, every noise draw: the split-conformal idea for a Gaussian
forecast, fitted where the configuration is chosen, never on the test mission. The one-epoch table is step 1.

Scores, per axis and pooled over the axes:
- coverage of the central 68.27 % and 95.45 % intervals (mu +- 1 and 2 sigma);
- NLL (the log score) and CRPS of the Gaussian forecast, from `scoringrules`;
- sharpness, the mean sigma;
- the reliability curve: the observed coverage of central intervals of nominal level 0.1 .. 0.9.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.errors import InputError
from stbeamsnet.names import columns, methods_of, std_columns, true_columns

LEVELS = (0.6827, 0.9545)  # mu +- 1 sigma, mu +- 2 sigma
RELIABILITY = tuple(np.round(np.arange(0.1, 1.0, 0.1), 1))  # nominal levels of the reliability curve


def uncertain(table: pd.DataFrame) -> list[str]:
    """Return the methods of a table that give a standard deviation."""
    return [m for m in methods_of(table) if set(std_columns(m)) <= set(table.columns)]


def table_steps(table: pd.DataFrame) -> np.ndarray:
    """Return each row's outage step (1-based): the table's `step`, or 1 for a one-epoch table."""
    return table["step"].to_numpy() if "step" in table else np.ones(len(table), dtype=int)


def errors(table: pd.DataFrame, method: str) -> tuple[np.ndarray, np.ndarray]:
    """Return a method's errors (N, 3) and standard deviations (N, 3); raise InputError on a missing or bad one."""
    sigma = table[std_columns(method)].to_numpy(np.float64)
    if not np.isfinite(sigma).all() or (sigma <= 0).any():
        bad = int(np.flatnonzero(~(np.isfinite(sigma) & (sigma > 0)).all(axis=1))[0])
        raise InputError(f"{method}: the standard deviation of row {bad} is {sigma[bad].tolist()}, not finite and > 0")
    return table[columns(method)].to_numpy(np.float64) - table[true_columns()].to_numpy(np.float64), sigma


def variance_scales(table: pd.DataFrame) -> dict[str, list[list[float]]]:
    """Return per method that gives a sigma the variance scale (steps, 3) of each step 1..max and axis."""
    step = table_steps(table)
    out = {}
    for m in uncertain(table):
        e, sigma = errors(table, m)
        z2 = (e / sigma) ** 2
        out[m] = [z2[step == s].mean(axis=0).tolist() for s in range(1, int(step.max()) + 1)]
    return out


def calibrate(table: pd.DataFrame, scales: dict[str, list[list[float]]]) -> pd.DataFrame:
    """Return the table with each method's sigma multiplied by the root of its scale at the row's step (the last
    step's beyond the scales); a method without scales keeps its own."""
    table = table.copy()
    step = table_steps(table)
    for m in uncertain(table):
        if m in scales:
            scale = np.asarray(scales[m], np.float64)
            table[std_columns(m)] = table[std_columns(m)].to_numpy() * np.sqrt(scale[np.minimum(step, len(scale)) - 1])
    return table


def coverage(e: np.ndarray, sigma: np.ndarray, level: float) -> np.ndarray:
    """Return the share (per column) of errors inside the central interval of `level` of N(0, sigma^2)."""
    from scipy import stats  # here: every train worker imports this module, and scipy.stats costs ~1 s

    half = stats.norm.ppf(0.5 + level / 2) * sigma
    return np.mean(np.abs(e) <= half, axis=0)


def scores(e: np.ndarray, sigma: np.ndarray) -> dict:
    """Return coverage, NLL, CRPS and sharpness of Gaussian forecasts with errors e (N, 3) and sigmas (N, 3)."""
    import scoringrules as sr

    zero = np.zeros_like(e)
    nll = sr.logs_normal(e, zero, sigma)  # scoringrules' log score: the negative log density, lower better
    crps = sr.crps_normal(e, zero, sigma)
    out = {f"coverage_{round(100 * lv)}": coverage(e, sigma, lv) for lv in LEVELS}
    out.update({"nll": nll.mean(axis=0), "crps_mps": crps.mean(axis=0), "sharpness_mps": sigma.mean(axis=0)})
    result = {k: {"axes": [float(x) for x in v], "pooled": float(np.mean(v))} for k, v in out.items()}
    result["rows"] = len(e)
    return result


def reliability(e: np.ndarray, sigma: np.ndarray) -> dict[str, list[float]]:
    """Return the observed coverage, pooled over the axes, of the central intervals of the nominal RELIABILITY."""
    return {"nominal": list(RELIABILITY), "observed": [float(coverage(e, sigma, lv).mean()) for lv in RELIABILITY]}


def uncertainty_metrics(tables: dict[str, list[pd.DataFrame]], steps=None) -> dict[str, dict]:
    """Return per method its scores and reliability over its tables (a network's seeds, every fold), pooled;
    with `steps` (1-based), per step of a long-outage table instead."""
    out = {}
    for m, group in tables.items():
        pairs = [(errors(t, m), table_steps(t)) for t in group]
        e = np.concatenate([p[0][0] for p in pairs])
        sigma = np.concatenate([p[0][1] for p in pairs])
        step = np.concatenate([p[1] for p in pairs])
        if steps is None:
            out[m] = {**scores(e, sigma), "reliability": reliability(e, sigma)}
        else:
            out[m] = {str(s): scores(e[step == s], sigma[step == s]) for s in steps if (step == s).any()}
    return out
