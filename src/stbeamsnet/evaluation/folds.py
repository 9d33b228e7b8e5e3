"""The train stage's fold x seed: train ST-BeamsNet, forecast the test mission's outages with every method.

The forecasts cover every test noise draw. The fold also forecasts the test mission under long outages
(the horizon evaluation) and exports its model for onboard use (model.export). Used by the DVC train
stage (outs at fixed paths) and by Hydra sweeps (outs in the sweep's folder).
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import pandas as pd
import torch

from stbeamsnet import tracking
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.samples import select
from stbeamsnet.data.split import Fold, fold_samples, newest_imu
from stbeamsnet.evaluation.forecasts import draw_predictions, horizon_table, table_metrics
from stbeamsnet.evaluation.horizon import horizon_metrics
from stbeamsnet.io import atomic_file, write_json
from stbeamsnet.model.export import export_torchscript, input_ranges
from stbeamsnet.model.network import ModelConfig, check_config
from stbeamsnet.model.training import TrainConfig, fit


@dataclass(frozen=True)
class FoldOutputs:
    model_dir: Path  # checkpoints: best.ckpt (the model), last.ckpt (resume); model.ts (onboard export)
    forecasts: Path  # every method's forecasts of the test outages under every noise draw
    metrics: Path  # their metrics (this seed, all draws)
    horizon: Path | None = None  # forecasts of the test mission under long outages, every draw

    @classmethod
    def under(cls, root: Path, paths, fold: str, seed: int, setup: str = "configured") -> FoldOutputs:
        """Return the outputs of one fold x seed under `root` (the repository, or a sweep job's folder)."""
        name = f"seed{seed}" if setup == "configured" else f"{setup}_seed{seed}"
        return cls(
            model_dir=root / paths.models / fold / name,
            forecasts=root / paths.forecasts / fold / f"{name}.csv",
            metrics=root / paths.fold_metrics / fold / f"{name}.json",
            horizon=root / paths.horizon / fold / f"{name}.csv",
        )


@dataclass(frozen=True)
class FoldRun:
    """What one train stage entry trains and scores: a fold's network of one setup and seed."""

    fold: Fold
    seed: int  # the training seed
    method: str  # MODEL, or PAPER for the paper's setup
    model: ModelConfig
    train: TrainConfig
    noise: NoiseConfig  # the unit under test: the fresh training draws and the test draws
    draws: int  # test noise draws (evaluate.noise_draws)
    draw_seed: int  # the seed of the test draws (the configuration's seed), never a training one
    imu_len: int  # IMU samples the network sees (train.imu_intervals DVL intervals)
    train_on: str = "all"
    horizon_s: int = 30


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
    samples: dict, run: FoldRun, stats: dict, outputs: FoldOutputs, track: Tracking | None, progress: bool = True
) -> dict:
    """Train one fold x seed, write its forecasts under every noise draw, their metrics, its long-outage forecasts
    and its onboard model, log it to MLflow; return the metrics."""
    fold = run.fold
    train_s, val_s, test_s = fold_samples(samples, fold, run.train_on, run.imu_len)
    check_config(run.model, imu_len=train_s["imu"].shape[1], dvl_len=train_s["dvl_past"].shape[1])
    logger, run_id, mlflow_client = False, None, None
    if track is not None:
        from lightning.pytorch.loggers import MLFlowLogger

        mlflow_client = tracking.client(track.uri)
        exp_id = tracking.experiment_id(mlflow_client, track.experiment)
        entry = f"{fold.name}/{run.method}/{run.seed}"
        parent = tracking.parent_run(mlflow_client, exp_id, track.params, entry, track.parent_name)
        params = {
            **track.params,
            "fold": fold.name,
            "seed": run.seed,
            "method": run.method,
            "git_commit": tracking.git_commit(),
        }
        run_id = tracking.child_run(
            mlflow_client,
            exp_id,
            parent,
            f"fold {fold.name} {run.method} seed {run.seed}",
            params,
            tags={tracking.ENTRY: entry},
        )
        logger = MLFlowLogger(
            experiment_name=track.experiment, tracking_uri=tracking.tracking_uri(track.uri), run_id=run_id
        )
    module = fit(
        train_s,
        val_s,
        stats,
        run.model,
        run.train,
        run.seed,
        ckpt_dir=outputs.model_dir,
        logger=logger,
        progress=progress,
        noise=run.noise,
    )
    table = draw_predictions(module, test_s, run.noise, run.draws, run.draw_seed, run.method)
    with atomic_file(outputs.forecasts) as f:
        table.to_csv(f, index=False, float_format="%.6f")
    metrics = table_metrics(pd.read_csv(outputs.forecasts).drop(columns="draw"))
    write_json(outputs.metrics, metrics)
    curves = None
    with one_thread():
        if outputs.horizon is not None:
            mission = newest_imu(select(samples, samples["mission"] == fold.test), run.imu_len)
            long = horizon_table(module, mission, run.horizon_s, run.noise, run.draws, run.draw_seed, run.method)
            with atomic_file(outputs.horizon) as f:
                long.to_csv(f, index=False, float_format="%.6f")
            curves = horizon_metrics(pd.read_csv(outputs.horizon), nav_frame=False)
        meta = {"fold": fold.name, "fit_missions": list(fold.fit), "seed": run.seed, "method": run.method}
        ranges = input_ranges(train_s["imu"], train_s["dvl_past"])
        export_torchscript(module, outputs.model_dir / "model.ts", meta, ranges=ranges)
    if track is not None:
        from stbeamsnet.plots import forecast_figure

        tracking.log_metrics(mlflow_client, run_id, metrics, prefix="test.")
        if curves is not None:
            tracking.log_curves(mlflow_client, run_id, curves, prefix="horizon.")
        figure = outputs.forecasts.with_suffix(".png")
        forecast_figure(table[table["draw"] == 0].drop(columns="draw"), f"{fold.name} (seed {run.seed})", figure)
        for path, folder in (
            (outputs.forecasts, None),
            (figure, None),
            (outputs.model_dir / "best.ckpt", None),
            (outputs.model_dir / "model.ts", None),
            (outputs.horizon, "horizon"),  # named like the forecasts: a folder of its own
        ):
            if path is not None and path.exists():
                mlflow_client.log_artifact(run_id, str(path), folder)
        figure.unlink(missing_ok=True)
        mlflow_client.set_terminated(run_id)
    return metrics
