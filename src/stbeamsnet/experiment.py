"""One fold of the experiment: train ST-BeamsNet, forecast the test mission's outages with every method.

Used by the DVC train stage (outs at fixed paths) and by Hydra sweeps (outs in the sweep's folder).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet import tracking
from stbeamsnet.baselines import BASELINES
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
    model_dir: Path          # checkpoints: best.ckpt (the model), last.ckpt (resume)
    predictions: Path        # <fold>.csv
    metrics: Path            # <fold>.json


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


def method_forecasts(module, test: dict) -> dict[str, np.ndarray]:
    """Return every method's forecasts (N, 3) of the test samples, ST-BeamsNet first."""
    out = {MODEL: forecast(module, test["imu"], test["dvl_past"])}
    for name, method in BASELINES.items():
        out[name] = np.asarray(method(test["dvl_past"].astype(np.float64), test["imu"], float(np.median(test["dt_s"]))))
    return out


def predictions_table(test: dict, forecasts: dict[str, np.ndarray]) -> pd.DataFrame:
    """Return the predictions table: mission, t_s, the true vector, then each method's vector."""
    table = {"mission": test["mission"], "t_s": test["t_s"]}
    table.update({f"{a}_true": test["target"][:, i].astype(np.float64) for i, a in enumerate(AXES)})
    for name, v in forecasts.items():
        table.update({f"{name}_{a}": v[:, i] for i, a in enumerate(AXES)})
    return pd.DataFrame(table)


def methods_of(table: pd.DataFrame) -> list[str]:
    """Return the method names present in a predictions table, in column order."""
    return [c[:-3] for c in table.columns if c.endswith("_vx") and c != "vx_true"]


def table_metrics(table: pd.DataFrame) -> dict[str, dict]:
    """Return {method: speed metrics} of a predictions table."""
    v_true = table[[f"{a}_true" for a in AXES]].to_numpy()
    return {m: speed_metrics(v_true, table[[f"{m}_{a}" for a in AXES]].to_numpy()) for m in methods_of(table)}


def run_fold(samples: dict, fold: Fold, stats: dict, model: ModelConfig, train: TrainConfig, seed: int,
             train_on: str, outputs: FoldOutputs, track: Tracking | None, progress: bool = True) -> dict:
    """Train one fold, write its predictions and metrics, log it to MLflow; return its metrics."""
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
    if track is not None:
        from stbeamsnet.plots import forecast_figure

        tracking.log_metrics(mlflow_client, run_id, metrics, prefix="test.")
        figure = outputs.predictions.with_suffix(".png")
        forecast_figure(table, fold.name, figure)
        for path in (outputs.predictions, figure, outputs.model_dir / "best.ckpt"):
            if path.exists():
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


def read_stats(split_dir: Path, fold: str) -> dict:
    """Return a fold's normalisation statistics."""
    return read_json(Path(split_dir) / "stats" / f"{fold}.json")

