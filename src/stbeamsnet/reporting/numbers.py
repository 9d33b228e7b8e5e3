"""The report's numbers: formatting, improvements over MA, multiples of the noise floor, error statistics,
the paper's published values. Every result comes from metrics.json, horizon.json or the prediction files."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from stbeamsnet.evaluation.metrics import speed_errors
from stbeamsnet.names import MA, MODEL, NETWORKS, ORACLE, columns, true_columns

# (key, label, decimals, higher is better): the rows of the paper's Table 2.
METRICS = (
    ("rmse", "RMSE [m/s]", 4, False),
    ("rmse_pct", "RMSE [%]", 3, False),
    ("mae", "MAE [m/s]", 4, False),
    ("mae_pct", "MAE [%]", 3, False),
    ("r2", "R^2", 4, True),
    ("vaf", "VAF [%]", 3, True),
)
AXIS_DECIMALS = 4
GAIN_DECIMALS = 1  # improvement over MA [%]
RATIO_DECIMALS = 2  # RMSE as a multiple of the oracle's
DISTANCE_DECIMALS = 2  # distance and position errors [m]
COST_LENGTHS_S = (1, 2, 5, 10, 15, 20, 30)  # outage lengths of the cost table (and the longest evaluated)
ERROR_DECIMALS = (4, 5)  # speed-error mean [m/s], variance [(m/s)^2]

# The paper's published values (SPEC.md): Table 1, Table 2 (test mission of mean speed 1.14 m/s), Fig. 4.
PAPER_TABLE1 = {"alpha": 2, "beta": 1, "gamma": 1, "D": 128, "h": 8, "ffe": 256, "b": 2, "k": 3}
PAPER_TABLE2 = {
    MODEL: {"rmse": 0.098, "rmse_pct": 8.574, "mae": 0.064, "mae_pct": 5.649, "r2": 0.978, "vaf": 97.997},
    MA: {"rmse": 0.134, "rmse_pct": 11.714, "mae": 0.096, "mae_pct": 8.395, "r2": 0.968, "vaf": 96.971},
}
PAPER_FIG4 = {MODEL: {"mean": 0.022, "var": 0.008}, MA: {"mean": 0.028, "var": 0.013}}
PAPER_MEAN_SPEED_MPS = 1.14


def fmt(value, decimals: int) -> str:
    """Return `value` with `decimals` decimals, or 'n/a' when it is missing or not finite."""
    if value is None or not math.isfinite(float(value)):
        return "n/a"
    return f"{float(value):.{decimals}f}"


def methods(metrics: dict) -> list[str]:
    """Return the methods of metrics.json: the networks first, MA next, the others in file order."""
    names = list(metrics["overall"])
    first = [m for m in (*NETWORKS, MA) if m in names]
    return first + [m for m in names if m not in first]


def gain(value: float, reference: float, higher_is_better: bool) -> float:
    """Return the improvement over the reference in %: positive is better, for errors and scores alike."""
    if not (math.isfinite(value) and math.isfinite(reference)) or reference == 0:
        return float("nan")
    return 100 * ((value - reference) if higher_is_better else (reference - value)) / abs(reference)


def improvements(metrics: dict) -> dict[str, dict[str, float]]:
    """Return {method: {metric: improvement over MA [%]}} of the pooled metrics, MA itself excluded."""
    overall = metrics["overall"]
    if MA not in overall:
        return {}
    ref = overall[MA]
    return {
        m: {key: gain(overall[m][key], ref[key], higher) for key, _, _, higher in METRICS}
        for m in methods(metrics)
        if m != MA
    }


def pooled(predictions: dict[str, pd.DataFrame]) -> pd.DataFrame:
    """Return the prediction tables of every fold, one after the other in fold order."""
    return pd.concat(list(predictions.values()), ignore_index=True)


def pooled_errors(predictions: dict[str, pd.DataFrame], names: list[str]) -> dict[str, np.ndarray]:
    """Return {method: speed errors |v_pred| - |v_true|} over the outage epochs of every fold, in fold order."""
    table_ = pooled(predictions)
    v_true = table_[true_columns()].to_numpy()
    return {m: speed_errors(v_true, table_[columns(m)].to_numpy()) for m in names}


def error_stats(predictions: dict[str, pd.DataFrame], names: list[str]) -> dict[str, dict[str, float]]:
    """Return {method: {mean_mps, var_mps2}} of the pooled speed errors (population variance)."""
    return {
        m: {"mean_mps": float(np.mean(e)), "var_mps2": float(np.var(e))}
        for m, e in pooled_errors(predictions, names).items()
    }


def over_oracle(metrics: dict) -> dict[str, float]:
    """Return {method: pooled RMSE / the oracle's} (1 would leave nothing to gain), the oracle excluded."""
    overall = metrics["overall"]
    if ORACLE not in overall:
        return {}
    floor = overall[ORACLE]["rmse"]
    return {m: overall[m]["rmse"] / floor if floor > 0 else float("nan") for m in methods(metrics) if m != ORACLE}


def at_lengths(horizon: dict) -> list[int]:
    """Return the indices of horizon.json's steps shown in the cost table: COST_LENGTHS_S and the longest."""
    steps = horizon["steps"]
    wanted = set(COST_LENGTHS_S) | ({steps[-1]} if steps else set())
    return [i for i, s in enumerate(steps) if s in wanted]


def comparison(metrics: dict, predictions: dict[str, pd.DataFrame], horizon: dict | None = None) -> dict:
    """Return the report's headline numbers (for `dvc metrics show`): improvement over MA, RMSE over the
    oracle's, speed-error stats and, with horizon.json, the errors at the end of the longest outage."""
    out = {
        "improvement_over_ma_pct": improvements(metrics),
        "rmse_over_oracle": over_oracle(metrics),
        "speed_error": error_stats(predictions, methods(metrics)),
    }
    if horizon and horizon["steps"]:
        out["longest_outage"] = {
            "length_s": horizon["steps"][-1],
            **{m: {k: v[-1] for k, v in c.items()} for m, c in horizon["methods"].items()},
        }
    return out
