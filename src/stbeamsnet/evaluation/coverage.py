"""Forecast uncertainty: its calibration on the validation missions and its scores on the test ones.

A method that gives a standard deviation (names.std_columns) gives one per axis and row, before calibration
(forecasts.method_runs). Calibration is a variance scale per outage step and axis, the mean of (e / sigma)^2
over the fold's validation missions' long outages, every noise draw: the split-conformal idea for a Gaussian
forecast, fitted where the configuration is chosen, never on the test mission. The one-epoch table is step 1.

That scale is itself an estimate, from one mission's few outages: a new error e is then sigma times a Student-t
of nu degrees of freedom, not a Gaussian (the prediction interval of a variance estimated from nu independent
squares). nu is the effective number of independent (e / sigma)^2 behind each scale (Kish's design effect, each
outage a cluster): a noise draw repeats its outage's dynamics, so late in an outage, where the dynamics dominate,
nu is about the number of outages, and at step 1, where the sensor noise does, about the number of rows. The
calibrated table carries nu (names.dof_columns); sigma stays the scale of that t, what the navigation EKF and
the exported files take as the standard deviation. Chosen on the validation missions alone
(benchmarks/calibration_screen.py): fitted on one mission and scored on every other, the t intervals covered
closer to nominal than the Gaussian ones.

Scores, per axis and pooled over the axes:
- coverage of the central 68.27 % and 95.45 % intervals (mu +- 1 and 2 sigma for a Gaussian, the t's quantiles
  with nu);
- NLL (the log score) and CRPS of the forecast distribution, from `scoringrules`;
- sharpness, the mean sigma;
- the reliability curve: the observed coverage of central intervals of nominal level 0.1 .. 0.9.
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.errors import InputError
from stbeamsnet.names import columns, dof_columns, methods_of, std_columns, true_columns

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


def dof(table: pd.DataFrame, method: str) -> np.ndarray:
    """Return a method's degrees of freedom (N, 3): its calibrated table's, infinite (a Gaussian) without them."""
    if set(dof_columns(method)) <= set(table.columns):
        return table[dof_columns(method)].to_numpy(np.float64)
    return np.full((len(table), 3), np.inf)


def effective_count(z2: np.ndarray, cluster: np.ndarray) -> np.ndarray:
    """Return the effective number (C,) of independent rows of z2 (N, C; C = 3 axes for a variance scale) whose mean
    is the scale: N over Kish's design effect, the mean's variance with the rows correlated within each cluster (the
    cluster-robust estimate) over its variance were they independent; at least 1, at most N."""
    n = len(z2)
    keys, index = np.unique(cluster, return_inverse=True)
    if len(keys) < 2:
        return np.ones(z2.shape[1])
    iid = z2.var(axis=0, ddof=1) / n
    sums = np.zeros((len(keys), z2.shape[1]))
    np.add.at(sums, index, z2 - z2.mean(axis=0))
    clustered = (sums**2).sum(axis=0) / n**2 * len(keys) / (len(keys) - 1)
    design = np.where(iid > 0, clustered / np.where(iid > 0, iid, 1.0), 1.0)
    return np.clip(n / np.maximum(design, 1.0), 1.0, n)


def variance_dof(table: pd.DataFrame) -> dict[str, list[list[float]]]:
    """Return per method that gives a sigma the degrees of freedom (steps, 3) of its variance scale at each step
    and axis: the effective count of its (e / sigma)^2, each outage a cluster of its noise draws."""
    step = table_steps(table)
    cluster = table["outage"].to_numpy() if "outage" in table else np.arange(len(table))
    out = {}
    for m in uncertain(table):
        e, sigma = errors(table, m)
        z2 = (e / sigma) ** 2
        out[m] = [effective_count(z2[step == s], cluster[step == s]).tolist() for s in range(1, int(step.max()) + 1)]
    return out


def variance_scales(table: pd.DataFrame) -> dict[str, list[list[float]]]:
    """Return per method that gives a sigma the variance scale (steps, 3) of each step 1..max and axis."""
    step = table_steps(table)
    out = {}
    for m in uncertain(table):
        e, sigma = errors(table, m)
        z2 = (e / sigma) ** 2
        out[m] = [z2[step == s].mean(axis=0).tolist() for s in range(1, int(step.max()) + 1)]
    return out


def calibrate(
    table: pd.DataFrame, scales: dict[str, list[list[float]]], dofs: dict[str, list[list[float]]] | None = None
) -> pd.DataFrame:
    """Return the table with each method's sigma multiplied by the root of its scale at the row's step (the last
    step's beyond the scales) and, with `dofs`, its degrees of freedom there (names.dof_columns); a method
    without scales keeps its own sigma and stays a Gaussian."""
    table = table.copy()
    step = table_steps(table)
    for m in uncertain(table):
        if m in scales:
            scale = np.asarray(scales[m], np.float64)
            table[std_columns(m)] = table[std_columns(m)].to_numpy() * np.sqrt(scale[np.minimum(step, len(scale)) - 1])
            if dofs is not None and m in dofs:
                nu = np.asarray(dofs[m], np.float64)
                table[dof_columns(m)] = nu[np.minimum(step, len(nu)) - 1]
    return table


def coverage(e: np.ndarray, sigma: np.ndarray, level: float, nu: np.ndarray | float = np.inf) -> np.ndarray:
    """Return the share (per column) of errors inside the central interval of `level` of sigma times a t of nu
    degrees of freedom (a Gaussian at the default, infinite nu)."""
    from scipy import stats  # here: every train worker imports this module, and scipy.stats costs ~1 s

    half = stats.t.ppf(0.5 + level / 2, nu) * sigma
    return np.mean(np.abs(e) <= half, axis=0)


def scores(e: np.ndarray, sigma: np.ndarray, nu: np.ndarray | None = None) -> dict:
    """Return coverage, NLL, CRPS and sharpness of forecasts with errors e (N, 3), scales sigma (N, 3) and degrees
    of freedom nu (N, 3; Gaussian forecasts where None or infinite)."""
    import scoringrules as sr

    nu = np.full_like(sigma, np.inf) if nu is None else np.asarray(nu, np.float64)
    zero, t = np.zeros_like(e), np.isfinite(nu)
    nll, crps = sr.logs_normal(e, zero, sigma), sr.crps_normal(e, zero, sigma)  # the log score: lower better
    if t.any():
        nll[t] = sr.logs_t(e[t], nu[t], 0.0, sigma[t])
        crps[t] = sr.crps_t(e[t], np.maximum(nu[t], 1.0 + 1e-6), 0.0, sigma[t])  # its mean: finite for nu > 1
    out = {f"coverage_{round(100 * lv)}": coverage(e, sigma, lv, nu) for lv in LEVELS}
    out.update({"nll": nll.mean(axis=0), "crps_mps": crps.mean(axis=0), "sharpness_mps": sigma.mean(axis=0)})
    result = {k: {"axes": [float(x) for x in v], "pooled": float(np.mean(v))} for k, v in out.items()}
    result["rows"] = len(e)
    return result


def reliability(e: np.ndarray, sigma: np.ndarray, nu: np.ndarray | float = np.inf) -> dict[str, list[float]]:
    """Return the observed coverage, pooled over the axes, of the central intervals of the nominal RELIABILITY."""
    observed = [float(coverage(e, sigma, lv, nu).mean()) for lv in RELIABILITY]
    return {"nominal": list(RELIABILITY), "observed": observed}


def uncertainty_metrics(tables: dict[str, list[pd.DataFrame]], steps=None) -> dict[str, dict]:
    """Return per method its scores and reliability over its tables (a network's seeds, every fold), pooled;
    with `steps` (1-based), per step of a long-outage table instead."""
    out = {}
    for m, group in tables.items():
        e = np.concatenate([errors(t, m)[0] for t in group])
        sigma = np.concatenate([errors(t, m)[1] for t in group])
        nu = np.concatenate([dof(t, m) for t in group])
        step = np.concatenate([table_steps(t) for t in group])
        if steps is None:
            out[m] = {**scores(e, sigma, nu), "reliability": reliability(e, sigma, nu)}
        else:
            out[m] = {str(s): scores(e[step == s], sigma[step == s], nu[step == s]) for s in steps if (step == s).any()}
    return out
