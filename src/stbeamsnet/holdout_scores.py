"""The hold-out's scores: every method's speed RMSE over its missions and across them, its long outages and its
navigation, each beside the folds' own figures (for comparison only: the folds shaped the configuration).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.errors import InputError
from stbeamsnet.evaluation.coverage import uncertain, uncertainty_metrics
from stbeamsnet.evaluation.horizon import horizon_metrics
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.metrics import speed_metrics
from stbeamsnet.evaluation.missions import across_missions
from stbeamsnet.io import read_json
from stbeamsnet.names import COMBINED, KF, MA, MA_TURN, MODEL, PAPER, TURNED
from stbeamsnet.navigation.clocks import ClockOffsets
from stbeamsnet.navigation.consistency import calibrated
from stbeamsnet.navigation.outages import (
    AS_STAMPED,
    add_tracks,
    gt_track,
    mission_tracks,
    outage_names,
    pooled_scores,
    read_gt_attitude,
    run_methods,
)


def navigation_scores(
    runs: list[tuple[pd.DataFrame, KalmanFilter]],
    samples: dict,
    ingested_dir: Path,
    outage_s: tuple[int, ...],
    offsets: ClockOffsets = AS_STAMPED,
    scales: list[dict[str, list[float]]] | None = None,
    adaptive: bool = True,
) -> dict:
    """Return the navigate stage's scores (navigation/outages.py) of the hold-out's long outages: every configured
    run's EKF through every outage of every mission, unaided, aided by each method with its standard deviation and
    by the true DVL, against the GT position read `offsets` later; every track pools all the runs, each with the
    filter it fitted and, with `scales` (per run: its fold's navigation.json `nees_scales`), the position
    covariance its fold calibrated; `adaptive`: navigate.adaptive, as the folds' navigate stage ran."""
    pooled: dict[str, list[dict]] = {}
    for k, (table, kf) in enumerate(runs):
        fold_scales = None if scales is None else {t: np.asarray(s) for t, s in scales[k].items()}
        _, methods = run_methods(table, MODEL, first=True)  # MA and MA-turn from every run: each its run's calibration
        for mission, rows in table.groupby("mission", sort=False):
            path = Path(ingested_dir) / f"{mission}.parquet"
            t_s, lla, _ = gt_track(path)
            rows = rows.reset_index(drop=True)
            attitude = read_gt_attitude(path)
            out, truth = mission_tracks(rows, samples, (t_s, lla), kf, methods, offsets, attitude, adaptive)
            add_tracks(pooled, calibrated(out, fold_scales), truth, outage_names(rows))
    return pooled_scores(pooled, outage_s)


def fold_navigation(navigation_path: Path | None) -> dict | None:
    """Return the navigate stage's track scores (navigation.json) of the folds, None without it."""
    if navigation_path is None or not Path(navigation_path).is_file():
        return None
    return read_json(navigation_path)["tracks"]


def fold_nees_scales(navigation_path: Path | None, folds: list[str]) -> list[dict[str, list[float]]] | None:
    """Return per run of `folds` its fold's position covariance scales (navigation.json `nees_scales`), None without
    navigation.json; raise InputError where it has none (an older navigate stage) or not the fold's."""
    if navigation_path is None or not Path(navigation_path).is_file():
        return None
    scales = read_json(navigation_path).get("nees_scales", {})
    missing = [f for f in folds if f not in scales]
    if missing:
        raise InputError(f"{navigation_path}: no NEES scales of fold {missing[0]}; rerun the navigate stage")
    return [scales[f] for f in folds]


def horizon_scores(tables: dict[str, pd.DataFrame]) -> dict:
    """Return the hold-out's long outages: per method and step, the speed RMSE [m/s], the RMS along-track distance
    error [m] and the RMS horizontal position error [m] in the navigation frame (the simulated attitude is exact)."""
    per = {m: horizon_metrics(t, nav_frame=True) for m, t in tables.items()}
    first = per[MODEL]
    return {
        "steps": first["steps"],
        "outages": first["outages"],
        "elapsed_s": first["elapsed_s"],
        "methods": {m: v["methods"][m] for m, v in per.items()},
    }


def rmse(truth: np.ndarray, rows: np.ndarray) -> float:
    """Return the speed RMSE [m/s] of forecasts (K, D, N, 3) of the N true vectors (N, 3), every row pooled."""
    k, d = rows.shape[:2]
    return speed_metrics(np.tile(truth, (k * d, 1)), rows.reshape(-1, 3))["rmse"]


def score(test: dict, forecasts: dict[str, np.ndarray], resamples: int, rng: np.random.Generator) -> dict:
    """Return every method's pooled and per-mission speed RMSE [m/s] and improvement over MA [%], and (not MA) the
    statistics across missions of its per-mission improvements."""
    missions = list(dict.fromkeys(test["mission"].tolist()))
    per = {
        m: {name: rmse(test["target"][test["mission"] == name], v[:, :, test["mission"] == name]) for name in missions}
        for m, v in forecasts.items()
    }
    pooled = {m: rmse(test["target"], v) for m, v in forecasts.items()}
    out = {}
    for m in forecasts:
        gains = [100 * (1 - per[m][name] / per[MA][name]) for name in missions]
        out[m] = {
            "rmse": pooled[m],
            "vs_ma_pct": 100 * (1 - pooled[m] / pooled[MA]),
            "missions": {name: {"rmse": per[m][name], "vs_ma_pct": g} for name, g in zip(missions, gains)},
        }
        if m != MA:
            out[m]["across_missions"] = across_missions(np.asarray(gains), resamples, rng)
        if m in (MODEL, COMBINED, TURNED, PAPER, KF, MA_TURN):
            out[m]["per_model_rmse"] = [rmse(test["target"], v[None]) for v in forecasts[m]]
    return out


def coverage_scores(runs: list[tuple[pd.DataFrame, KalmanFilter]], steps: list[int]) -> dict:
    """Return per method that gives a standard deviation and per step of `steps` its coverage, NLL, CRPS and
    sharpness (coverage.uncertainty_metrics) over every configured run's long-outage table, each calibrated on its
    run's validation missions."""
    tables: dict[str, list[pd.DataFrame]] = {}
    for table, _ in runs:
        for m in uncertain(table):
            tables.setdefault(m, []).append(table)
    return uncertainty_metrics(tables, steps=steps)


def fold_coverage(horizon_path: Path | None) -> dict | None:
    """Return the folds' coverage per method and step (the evaluate stage's horizon.json "uncertainty"), None
    without it."""
    if horizon_path is None or not Path(horizon_path).is_file():
        return None
    return read_json(horizon_path).get("uncertainty")


def fold_horizon(horizon_path: Path | None) -> dict | None:
    """Return {method: speed RMSE [m/s] per step} of the folds' long outages (the evaluate stage's horizon.json),
    None without it."""
    if horizon_path is None or not Path(horizon_path).is_file():
        return None
    return {m: v["rmse"] for m, v in read_json(horizon_path)["methods"].items()}


def fold_figures(metrics_path: Path | None) -> dict | None:
    """Return {method: {rmse, vs_ma_pct}} pooled over the folds (the evaluate stage's verdict), None without it."""
    if metrics_path is None or not Path(metrics_path).is_file():
        return None
    overall = read_json(metrics_path).get("verdict", {}).get("overall", {})
    return {m: {"rmse": v["rmse"], "vs_ma_pct": v["vs_ma_pct"]} for m, v in overall.items()}
