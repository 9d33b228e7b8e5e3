"""The train stage's fold: train ST-BeamsNet, forecast the test mission's outages with every method.

The fold also forecasts the test mission under long outages (the horizon evaluation) and exports its
model for onboard use (model.export). Used by the DVC train stage (outs at fixed paths) and by Hydra
sweeps (outs in the sweep's folder).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import torch

from stbeamsnet import tracking
from stbeamsnet.data.samples import select
from stbeamsnet.data.split import Fold, fold_samples
from stbeamsnet.evaluation.forecasts import horizon_table, method_forecasts, predictions_table, table_metrics
from stbeamsnet.evaluation.horizon import horizon_metrics
from stbeamsnet.io import atomic_file, write_json
from stbeamsnet.model.export import export_torchscript, input_ranges
from stbeamsnet.model.network import ModelConfig, check_config
from stbeamsnet.model.training import TrainConfig, fit


@dataclass(frozen=True)
class FoldOutputs:
    model_dir: Path  # checkpoints: best.ckpt (the model), last.ckpt (resume); model.ts (onboard export)
    predictions: Path  # <fold>.csv
    metrics: Path  # <fold>.json
    horizon: Path | None = None  # <fold>.csv: forecasts of the test mission under long outages


@dataclass(frozen=True)
class Tracking:
    uri: str
    experiment: str
    parent_name: str
    params: dict  # the whole configuration, logged on every run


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


def run_fold(
    samples: dict,
    fold: Fold,
    stats: dict,
    model: ModelConfig,
    train: TrainConfig,
    seed: int,
    train_on: str,
    outputs: FoldOutputs,
    track: Tracking | None,
    progress: bool = True,
    horizon_s: int = 30,
) -> dict:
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
        run_id = tracking.child_run(
            mlflow_client,
            exp_id,
            parent,
            f"fold {fold.name}",
            {**track.params, "fold": fold.name, "git_commit": tracking.git_commit()},
        )
        logger = MLFlowLogger(
            experiment_name=track.experiment, tracking_uri=tracking.tracking_uri(track.uri), run_id=run_id
        )
    module = fit(
        train_s, val_s, stats, model, train, seed, ckpt_dir=outputs.model_dir, logger=logger, progress=progress
    )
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
        export_torchscript(
            module,
            outputs.model_dir / "model.ts",
            {"fold": fold.name, "fit_missions": list(fold.fit)},
            ranges=input_ranges(train_s["imu"], train_s["dvl_past"]),
        )
    if track is not None:
        from stbeamsnet.plots import forecast_figure

        tracking.log_metrics(mlflow_client, run_id, metrics, prefix="test.")
        if curves is not None:
            tracking.log_curves(mlflow_client, run_id, curves, prefix="horizon.")
        figure = outputs.predictions.with_suffix(".png")
        forecast_figure(table, fold.name, figure)
        for path, folder in (
            (outputs.predictions, None),
            (figure, None),
            (outputs.model_dir / "best.ckpt", None),
            (outputs.model_dir / "model.ts", None),
            (outputs.horizon, "horizon"),  # named <fold>.csv like the predictions: a folder of its own
        ):
            if path is not None and path.exists():
                mlflow_client.log_artifact(run_id, str(path), folder)
        figure.unlink(missing_ok=True)
        mlflow_client.set_terminated(run_id)
    return metrics
