"""A mission's own scale of each method's uncertainty, from its one-step errors while the DVL was measured.

A fold's variance scales (coverage.py) come from its one validation mission, and missions differ: on the nine
real logs the log of a method's scale at one step varies from mission to mission several times more than its
sampling explains, and a mission's scale at the first missing epoch follows its scale later on (docs/navigation.md).
Onboard the vehicle sees the first: until the DVL goes silent, every method's one-step forecast can be compared
with the vector the DVL then measures, r = v_forecast - v_measured. So each outage's standard deviations, every
step and axis, are multiplied by sqrt(rho),

    rho = (nu0 + sum r^2 / c) / (nu0 + N),

the sum over the N measured epochs of its mission before the outage's first, c the mean r^2 over the fold's
validation mission's measured epochs (rho is 1 there on average), and nu0 (evaluate.prior_epochs) the weight of
rho = 1 in epochs: the posterior mean of the mission's variance ratio under a prior worth nu0 epochs, 1 with no
epoch seen yet. The validation tables are adapted the same way before their scales are fitted, so the scales
calibrate what is left once the mission's own level is known. Each outage is scored as if it were the mission's
only one: the epochs before it had their DVL, as the horizon evaluation assumes of its n past vectors; the
one-epoch protocol's outage epochs never give a residual.

The measured vectors are the clean ones through the unit under test, under a noise draw of their own (MEASURED),
none of a test draw's. Chosen on the validation missions alone (benchmarks/mission_scale_screen.py).
"""

from __future__ import annotations

import numpy as np
import pandas as pd

from stbeamsnet.data.beams import NoiseConfig, unit_under_test
from stbeamsnet.data.dataset import draw_rng
from stbeamsnet.data.samples import select
from stbeamsnet.errors import ConfigError
from stbeamsnet.evaluation.coverage import uncertain
from stbeamsnet.evaluation.forecasts import method_runs
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.names import MODEL, PARTNERS, columns, methods_of, std_columns

MEASURED = 10_000  # the noise draw of the measured vectors (draw_rng): beyond any evaluate.noise_draws


def check_prior(nu0: float | None) -> None:
    """Raise ConfigError unless nu0 is None (no adaptation) or a positive number of epochs."""
    if nu0 is not None and not (np.isfinite(nu0) and nu0 > 0):
        raise ConfigError(f"evaluate.prior_epochs must be > 0 epochs, or null (no adaptation), got {nu0}")


def one_step_residuals(
    module,
    samples: dict,
    noise: NoiseConfig,
    seed: int,
    name: str = MODEL,
    kf: KalmanFilter | None = None,
    turn: TurnModel | None = None,
    weights: dict[str, list[list[float]]] | None = None,
) -> pd.DataFrame:
    """Return mission, t_s and the one-step residual (columns(m)) of every method that gives a sigma at every
    measured epoch of `samples` (the outage epochs left out); `weights`: each combination's
    (combination.WEIGHT_KEYS'), whose step-1 weight combines the one-step forecasts."""
    measured = select(samples, ~np.asarray(samples["is_outage"], bool))
    forecasts, stds = method_runs(module, measured, np.zeros(len(measured["t_s"]), int), name, kf, noise, turn)
    forecasts = {m: v for m, v in forecasts.items() if m in stds}  # those that give a sigma to rescale
    for combo, w in (weights or {}).items():
        w1 = np.asarray(w[0], np.float64)
        forecasts[combo] = w1 * forecasts[MODEL] + (1 - w1) * forecasts[PARTNERS[combo]]
    target = np.asarray(measured["target"], np.float64)
    vector = np.zeros_like(target)
    for mission in np.unique(measured["mission"]):
        rows = measured["mission"] == mission
        vector[rows] = unit_under_test(target[rows], noise, draw_rng(seed, str(mission), MEASURED))
    table = {"mission": measured["mission"], "t_s": np.asarray(measured["t_s"], np.float64)}
    for m, v in forecasts.items():
        table.update({c: (v - vector)[:, i] for i, c in enumerate(columns(m))})
    return pd.DataFrame(table).sort_values(["mission", "t_s"], kind="stable").reset_index(drop=True)


def residual_variance(residuals: pd.DataFrame) -> dict[str, list[float]]:
    """Return c per method: the mean squared one-step residual (3,) per axis."""
    return {m: np.mean(residuals[columns(m)].to_numpy() ** 2, axis=0).tolist() for m in methods_of(residuals)}


def outage_start(table: pd.DataFrame) -> np.ndarray:
    """Return each row's outage's first t_s: the row's own in a one-epoch table (no `outage` column)."""
    if "outage" not in table:
        return table["t_s"].to_numpy(np.float64)
    keys = [k for k in ("mission", "outage", "draw", "seed") if k in table]
    return table.groupby(keys, sort=False)["t_s"].transform("min").to_numpy(np.float64)


def mission_ratio(table: pd.DataFrame, residuals: pd.DataFrame, c: list[float], method: str, nu0: float) -> np.ndarray:
    """Return rho (N, 3) of each row of `table` for `method` (module docstring); 1 in a mission without residuals."""
    start = outage_start(table)
    rho = np.ones((len(table), 3))
    missions = table["mission"].to_numpy()
    for mission, rows in residuals.groupby("mission", sort=False):
        at = missions == mission
        r2 = rows[columns(method)].to_numpy(np.float64) ** 2 / np.asarray(c, np.float64)
        cum = np.vstack([np.zeros(3), np.cumsum(r2, axis=0)])
        before = np.searchsorted(rows["t_s"].to_numpy(), start[at], side="left")
        rho[at] = (nu0 + cum[before]) / (nu0 + before[:, None])
    return rho


def adapt(table: pd.DataFrame, residuals: pd.DataFrame, c: dict[str, list[float]], nu0: float | None) -> pd.DataFrame:
    """Return the table with the sigma of every method in `c` multiplied by sqrt(rho); as it is where nu0 is None."""
    if nu0 is None:
        return table
    table = table.copy()
    for m in uncertain(table):
        if m in c:
            rho = mission_ratio(table, residuals, c[m], m, nu0)
            table[std_columns(m)] = table[std_columns(m)].to_numpy(np.float64) * np.sqrt(rho)
    return table
