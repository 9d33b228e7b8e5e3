"""The evaluate stage: metrics of every method from the folds' prediction files, per fold and pooled."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.evaluation.forecasts import table_metrics
from stbeamsnet.evaluation.horizon import horizon_metrics
from stbeamsnet.io import write_json


def summarise(fold_metrics: dict[str, dict], tables: list[pd.DataFrame]) -> dict:
    """Return metrics.json: per fold, and overall (pooled outage epochs, mean and std over folds)."""
    pooled = table_metrics(pd.concat(tables, ignore_index=True))
    overall = {}
    for method, values in pooled.items():
        per_fold = [fold_metrics[f][method] for f in fold_metrics]
        scalar = [k for k, v in values.items() if not isinstance(v, dict)]
        overall[method] = {
            **values,
            "fold_mean": {k: float(np.mean([m[k] for m in per_fold])) for k in scalar},
            "fold_std": {k: float(np.std([m[k] for m in per_fold])) for k in scalar},
        }
    return {"folds": fold_metrics, "overall": overall}


def evaluate(predictions_dir: Path, folds: list[str], out_path: Path) -> dict:
    """Write metrics.json from the folds' prediction files; return it."""
    tables = {f: pd.read_csv(Path(predictions_dir) / f"{f}.csv") for f in folds}
    metrics = summarise({f: table_metrics(t) for f, t in tables.items()}, list(tables.values()))
    write_json(out_path, metrics)
    return metrics


def evaluate_horizon(horizon_dir: Path, folds: list[str], out_path: Path, nav_frame: bool) -> dict:
    """Write horizon.json from the folds' long-outage forecasts: pooled curves per method, and per fold; return it.

    `nav_frame`: the GT attitude is exact (simulated missions), so the horizontal position error is meaningful.
    """
    tables = {f: pd.read_csv(Path(horizon_dir) / f"{f}.csv") for f in folds}
    pooled = horizon_metrics(pd.concat(list(tables.values()), ignore_index=True), nav_frame)
    out = {
        **pooled,
        "nav_frame": nav_frame,
        "folds": {
            f: {"outages": m["outages"], "methods": {k: {"rmse": v["rmse"]} for k, v in m["methods"].items()}}
            for f, m in ((f, horizon_metrics(t, nav_frame=False)) for f, t in tables.items())
        },
    }
    write_json(out_path, out)
    return out
