"""One fold of the experiment: train ST-BeamsNet, forecast the test mission's outages with every method.

Every method: ST-BeamsNet, the baselines and the noise-floor oracle. An outage of several epochs is
forecast recursively (horizon.py); the fold also forecasts the test mission under long outages (the
horizon evaluation) and exports its model for onboard use (export.py).

Used by the DVC train stage (outs at fixed paths) and by Hydra sweeps (outs in the sweep's folder).
"""
from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from stbeamsnet import tracking
from stbeamsnet.baselines import BASELINES
from stbeamsnet.export import export_torchscript
from stbeamsnet.horizon import (ORACLE, Forecaster, horizon_metrics, long_outages, methods_of, oracle_forecast,
                                outage_steps, recursive_forecast)
from stbeamsnet.io import atomic_file, read_json, write_json
from stbeamsnet.metrics import speed_metrics
from stbeamsnet.model import ModelConfig, check_config
from stbeamsnet.splits import Fold
from stbeamsnet.training import TrainConfig, fit, forecast
from stbeamsnet.windows import select, training_mask

MODEL = "st_beamsnet"
AXES = ("vx", "vy", "vz")


@dataclass(frozen=True)
class FoldOutputs:
    model_dir: Path          # checkpoints: best.ckpt (the model), last.ckpt (resume); model.ts (onboard export)
    predictions: Path        # <fold>.csv
    metrics: Path            # <fold>.json
    horizon: Path | None = None  # <fold>.csv: forecasts of the test mission under long outages


@dataclass(frozen=True)
class Tracking:
    uri: str
    experiment: str
    parent_name: str
    params: dict             # the whole configuration, logged on every run


def fold_samples(samples: dict, fold: Fold, train_on: str) -> tuple[dict, dict, dict]:
    """Return the (train, validation, test) samples of a fold; test holds the outage epochs only."""
    train = select(samples, training_mask(samples, fold.fit, train_on))
    val = select(samples, training_mask(samples, fold.val, train_on))
    test = select(samples, (samples["mission"] == fold.test) & samples["is_outage"])
    return train, val, test


def forecasters(module, dt_s: float) -> dict[str, Forecaster]:
    """Return every forecasting method as f(imu, dvl_past) -> (N, 3): ST-BeamsNet first, then the baselines."""
    out = {MODEL: lambda imu, dvl: forecast(module, imu, dvl)}
    for name, method in BASELINES.items():
        out[name] = lambda imu, dvl, method=method: np.asarray(method(dvl, imu, dt_s))
    return out


def method_forecasts(module, test: dict, step: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """Return every method's forecasts (N, 3) of the test samples, ST-BeamsNet first and the oracle last.

    Samples of consecutive epochs form one outage, forecast recursively; `step` (each sample's step in
    its outage) defaults to the runs of consecutive epochs in `test`.
    """
    step = outage_steps(test["mission"], test["epoch"]) if step is None else step
    out = {name: recursive_forecast(f, test["imu"], test["dvl_past"], step)
           for name, f in forecasters(module, float(np.median(test["dt_s"])) if len(step) else 1.0).items()}
    out[ORACLE] = oracle_forecast(test["dvl_past"], test["dvl_past_clean"], test["target"], step)
    return out


def predictions_table(test: dict, forecasts: dict[str, np.ndarray]) -> pd.DataFrame:
    """Return the predictions table: mission, t_s, the true vector, then each method's vector."""
    table = {"mission": test["mission"], "t_s": test["t_s"]}
    table.update({f"{a}_true": test["target"][:, i].astype(np.float64) for i, a in enumerate(AXES)})
    for name, v in forecasts.items():
        table.update({f"{name}_{a}": v[:, i] for i, a in enumerate(AXES)})
    return pd.DataFrame(table)


def horizon_table(module, mission_samples: dict, max_s: int) -> pd.DataFrame:
    """Return every method's forecasts of one mission's long outages: one row per outage and step (1..max_s),
    with the interval, the GT attitude and the true vector of each step."""
    outages = long_outages(mission_samples, max_s)
    forecasts = predictions_table(outages, method_forecasts(module, outages, outages["step"]))
    roll, pitch, yaw = outages["attitude"].T
    front = pd.DataFrame({"mission": outages["mission"], "outage": outages["outage"], "step": outages["step"] + 1,
                          "t_s": outages["t_s"], "dt_s": outages["dt_s"], "gt_roll": roll, "gt_pitch": pitch,
                          "gt_yaw": yaw})
    return pd.concat([front, forecasts.drop(columns=["mission", "t_s"])], axis=1)


def table_metrics(table: pd.DataFrame) -> dict[str, dict]:
    """Return {method: speed metrics} of a predictions table."""
    v_true = table[[f"{a}_true" for a in AXES]].to_numpy()
    return {m: speed_metrics(v_true, table[[f"{m}_{a}" for a in AXES]].to_numpy()) for m in methods_of(table)}


@contextlib.contextmanager
def one_thread():
    """Run the block with one torch thread, then restore the count.

    The horizon evaluation forecasts a few outages at a time, 30 steps in a row: on one thread that
    takes 0.1 s; on two, when the other core is busy, each small call waits for it and the same work
    took 5 to 8 s (2-CPU VM, tiny profile on three real missions).
    """
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def run_fold(samples: dict, fold: Fold, stats: dict, model: ModelConfig, train: TrainConfig, seed: int,
             train_on: str, outputs: FoldOutputs, track: Tracking | None, progress: bool = True,
             horizon_s: int = 30) -> dict:
    """Train one fold, write its predictions, metrics, long-outage forecasts and onboard model, log it to MLflow;
    return its metrics."""
    train_s, val_s, test_s = fold_samples(samples, fold, train_on)
    check_config(model, imu_len=train_s["imu"].shape[1], dvl_len=train_s["dvl_past"].shape[1])
    logger, run_id, mlflow_client = False, None, None
    if track is not None:
        from lightning.pytorch.loggers import MLFlowLogger

        mlflow_client = tracking.client(track.uri)
        exp_id = tracking.experiment_id(mlflow_client, track.experiment)
        parent = tracking.parent_run(mlflow_client, exp_id, track.params, fold.name, track.parent_name)
        run_id = tracking.child_run(mlflow_client, exp_id, parent, f"fold {fold.name}",
                                    {**track.params, "fold": fold.name, "git_commit": tracking.git_commit()})
        logger = MLFlowLogger(experiment_name=track.experiment, tracking_uri=tracking.tracking_uri(track.uri),
                              run_id=run_id)
    module = fit(train_s, val_s, stats, model, train, seed, ckpt_dir=outputs.model_dir, logger=logger,
                 progress=progress)
    table = predictions_table(test_s, method_forecasts(module, test_s))
    with atomic_file(outputs.predictions) as f:
        table.to_csv(f, index=False, float_format="%.6f")
    metrics = table_metrics(pd.read_csv(outputs.predictions))
    write_json(outputs.metrics, metrics)
    curves = None
    with one_thread():
        if outputs.horizon is not None:
            long = horizon_table(module, select(samples, samples["mission"] == fold.test), horizon_s)
            with atomic_file(outputs.horizon) as f:
                long.to_csv(f, index=False, float_format="%.6f")
            curves = horizon_metrics(pd.read_csv(outputs.horizon), nav_frame=False)
        export_torchscript(module, outputs.model_dir / "model.ts", {"fold": fold.name, "fit_missions": list(fold.fit)})
    if track is not None:
        from stbeamsnet.plots import forecast_figure

        tracking.log_metrics(mlflow_client, run_id, metrics, prefix="test.")
        if curves is not None:
            log_curves(mlflow_client, run_id, curves, prefix="horizon.")
        figure = outputs.predictions.with_suffix(".png")
        forecast_figure(table, fold.name, figure)
        for path in (outputs.predictions, figure, outputs.model_dir / "best.ckpt", outputs.model_dir / "model.ts",
                     outputs.horizon):
            if path is not None and path.exists():
                mlflow_client.log_artifact(run_id, str(path))
        figure.unlink(missing_ok=True)
        mlflow_client.set_terminated(run_id)
    return metrics


def summarise(fold_metrics: dict[str, dict], tables: list[pd.DataFrame]) -> dict:
    """Return metrics.json: per fold, and overall (pooled outage epochs, mean and std over folds)."""
    pooled = table_metrics(pd.concat(tables, ignore_index=True))
    overall = {}
    for method, values in pooled.items():
        per_fold = [fold_metrics[f][method] for f in fold_metrics]
        scalar = [k for k, v in values.items() if not isinstance(v, dict)]
        overall[method] = {**values,
                           "fold_mean": {k: float(np.mean([m[k] for m in per_fold])) for k in scalar},
                           "fold_std": {k: float(np.std([m[k] for m in per_fold])) for k in scalar}}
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
    out = {**pooled, "nav_frame": nav_frame,
           "folds": {f: {"outages": m["outages"], "methods": {k: {"rmse": v["rmse"]} for k, v in m["methods"].items()}}
                     for f, m in ((f, horizon_metrics(t, nav_frame=False)) for f, t in tables.items())}}
    write_json(out_path, out)
    return out


def log_curves(mlflow_client, run_id: str, curves: dict, prefix: str = "") -> None:
    """Log horizon curves to MLflow as `prefix<method>.<metric>`, one value per outage step (MLflow's step)."""
    from mlflow.entities import Metric
    import time

    now = int(time.time() * 1000)
    metrics = [Metric(f"{prefix}{method}.{name}", float(v), now, step)
               for method, values in curves["methods"].items() for name, series in values.items()
               for step, v in zip(curves["steps"], series)]
    for i in range(0, len(metrics), 1000):  # MLflow's batch limit
        mlflow_client.log_batch(run_id, metrics=metrics[i:i + 1000])


def read_stats(split_dir: Path, fold: str) -> dict:
    """Return a fold's normalisation statistics."""
    return read_json(Path(split_dir) / "stats" / f"{fold}.json")

