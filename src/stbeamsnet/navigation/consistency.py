"""How sure a navigation track is: the NEES of its horizontal position and that covariance's calibration.

A consistent filter's NEES of the horizontal position is chi-square with 2 degrees of freedom. Each track's
position covariance is scaled per step by its validation missions' mean NEES over 2 (`mean_scale`), times the
predictive factor of a mean of so few outages (`predictive_factor`) and, with two validation missions or more,
the factor of how much missions differ (`between_missions_factor`); `calibrated` applies the scales and keeps
the NEES from before as `nees_raw`.
"""

from __future__ import annotations

import numpy as np

from stbeamsnet.evaluation.coverage import effective_count

MIN_DOF = 3.0  # the fewest degrees of freedom a NEES scale is taken to have: F(2, 3)'s mean is 3 (`predictive_factor`)


def nees_bounds(k: float, dof: int = 2) -> list[float]:
    """Return the two-sided 95 % bounds of the mean NEES over k independent outages of a consistent filter
    (chi-square; k may be an effective count)."""
    from scipy import stats

    return [float(stats.chi2.ppf(p, dof * k) / k) for p in (0.025, 0.975)]


def horizontal_nees(error: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """Return e_h^T P_hh^-1 e_h (K, L) of horizontal position errors (K, L, 3) and covariances (K, L, 3, 3)."""
    e = error[..., :2]
    return np.einsum("kli,kli->kl", e, np.linalg.solve(cov[..., :2, :2], e[..., None])[..., 0])


def mean_scale(nees: list[np.ndarray], outages: list[np.ndarray]) -> np.ndarray:
    """Return the position covariance's scale (L,) at each step from NEES (K, L) arrays and each row's outage (K,),
    named "mission:outage": their mean over 2 (a consistent filter's mean), times its `predictive_factor` and its
    `between_missions_factor`."""
    nees_all, outage = np.concatenate(nees), np.concatenate(outages)
    mean = nees_all.mean(axis=0)
    factor = predictive_factor(nees_all, outage) * between_missions_factor(nees_all, outage)
    return np.maximum(mean / 2 * factor, np.finfo(float).tiny)


def log_spread(values: np.ndarray, mission: np.ndarray, cluster: np.ndarray) -> np.ndarray:
    """Return (C,) the variance across missions of the log of each mission's mean of `values` (N, C), less what
    the sampling of its rows gives it (a mission's mean's variance, its rows clustered by `cluster`, over the mean's
    square): the method-of-moments estimate of the between-missions variance tau^2 of a log scale, not clipped.
    Zeros with fewer than two missions: one mission cannot tell its level from another's."""
    keys = np.unique(mission)
    if len(keys) < 2:
        return np.zeros(values.shape[1])
    logs, sampling = [], []
    for key in keys:
        rows = values[mission == key]
        mean = np.maximum(rows.mean(axis=0), np.finfo(float).tiny)
        spread = rows.var(axis=0, ddof=1) if len(rows) > 1 else np.zeros(values.shape[1])
        logs.append(np.log(mean))
        sampling.append(spread / effective_count(rows, cluster[mission == key]) / mean**2)
    return np.var(logs, axis=0, ddof=1) - np.mean(sampling, axis=0)


def between_missions_factor(nees: np.ndarray, outage: np.ndarray) -> np.ndarray:
    """Return exp(tau^2 / n) (L,): the mean over a new mission of its NEES over 2 times a scale averaged over n
    validation missions, were each mission's own scale log-normal about the missions' level with a variance tau^2
    (the new mission's scale over that average then has that mean). A mission's level is its GT's, its frames' and
    its forecasts' error, which no scale of other missions knows; `predictive_factor` covers only the sampling of
    the outages inside them. tau^2 is `log_spread` of the missions' mean NEES, pooled over the steps (one pair of
    missions gives one degree of freedom a step), at least 0; 1 with one mission. `outage` names each row
    "mission:outage"."""
    mission = np.array([str(name).rsplit(":", 1)[0] for name in outage])
    n = len(np.unique(mission))
    tau2 = max(0.0, float(np.mean(log_spread(nees, mission, outage)))) if n > 1 else 0.0
    return np.full(nees.shape[1], np.exp(tau2 / n))


def predictive_factor(nees: np.ndarray, outage: np.ndarray) -> np.ndarray:
    """Return nu / (nu - 2) (L,): the mean NEES over 2 on a new outage of a covariance scaled by a mean over 2 of
    nu degrees of freedom (the NEES of the new outage over that mean is 2 F(2, nu)), as a forecast's t stands for
    its variance scale's own uncertainty (evaluation/coverage.py). nu = 2 mean^2 / var(mean), Satterthwaite's, the
    mean's variance clustered by outage (its noise draws and runs repeat its dynamics); at least MIN_DOF."""
    n_eff = effective_count(nees, outage)
    spread = nees.var(axis=0, ddof=1) if len(nees) > 1 else np.zeros(nees.shape[1])
    mean = nees.mean(axis=0)
    nu = np.where(spread > 0, 2 * mean**2 * n_eff / np.where(spread > 0, spread, 1.0), np.inf)
    return 1.0 / (1.0 - 2.0 / np.maximum(nu, MIN_DOF))  # nu / (nu - 2), 1 for an infinite nu


def calibrated(out: dict, scales: dict[str, np.ndarray] | None) -> dict:
    """Return `tracks`' output with each track's position covariance scaled per step (`nees_scales`) and its NEES
    before that as `nees_raw`; as it was without scales."""
    if scales is None:
        return out
    result = {}
    for track, t in out.items():
        raw = horizontal_nees(t["error"], t["cov"])
        scale = scales[track][None, : t["cov"].shape[1], None, None]
        result[track] = {**t, "cov": t["cov"] * scale, "nees_raw": raw}
    return result
