"""The train stage's fold x seed: train ST-BeamsNet, forecast the test mission's outages with every method.

The forecasts cover every test noise draw. The fold also forecasts the test mission under long outages
(the horizon evaluation) and, where FoldRun.export says so (train.export: the first seed of each fold by
default), exports its model for onboard use (model.export: model.ts and model.onnx).
Used by the DVC train stage (outs at fixed paths) and by Hydra sweeps (outs in the sweep's folder).

Tracked, the child run also gets the dataset as its input and, when exported, the model as an MLflow
model (a pyfunc around model.onnx, model/serving.py) registered under the experiment's name with its fold,
seed and method as tags; the alias `best` (`best_paper` for the paper's setup) moves to the version with
the lowest validation speed RMSE [m/s] among this configuration's exported folds and seeds. Validation,
not test: the test mission must choose nothing; RMSE in m/s, not the loss, which each fold normalises by
its own spread.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from stbeamsnet import tracking
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.samples import select
from stbeamsnet.data.split import Fold, fold_samples, newest_imu
from stbeamsnet.errors import ConfigError
from stbeamsnet.evaluation.adaptive import adapt, one_step_residuals, residual_variance
from stbeamsnet.evaluation.combination import WEIGHT_KEYS, combination_weights, combine
from stbeamsnet.evaluation.coverage import calibrate, variance_dof, variance_scales
from stbeamsnet.evaluation.forecasts import draw_predictions, horizon_table, table_metrics
from stbeamsnet.evaluation.horizon import horizon_metrics
from stbeamsnet.evaluation.kalman import KalmanFilter, fit_kalman, measurement_variance
from stbeamsnet.evaluation.metrics import speed_metrics
from stbeamsnet.evaluation.turn import TurnModel, can_fit, fit_turn
from stbeamsnet.io import atomic_file, write_json
from stbeamsnet.model.export import export_onnx, export_torchscript, input_ranges
from stbeamsnet.model.network import ModelConfig, check_config, raw_channels
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.model.training import fit, forecast
from stbeamsnet.names import KF, MA, MA_TURN, MODEL, PARTNERS, run_name


@dataclass(frozen=True)
class FoldOutputs:
    model_dir: Path  # checkpoints: best.ckpt (the model), last.ckpt (resume); model.ts, model.onnx (onboard export)
    forecasts: Path  # every method's forecasts of the test outages under every noise draw
    metrics: Path  # their metrics (this seed, all draws)
    horizon: Path | None = None  # forecasts of the test mission under long outages, every draw
    validation: Path | None = None  # the validation missions' scores, one-epoch and long outages: what chooses
    validation_horizon: Path | None = None  # their long-outage forecasts, calibrated: what calibrates the navigation

    @classmethod
    def under(cls, root: Path, paths, fold: str, seed: int, setup: str = "configured") -> FoldOutputs:
        """Return the outputs of one fold x seed under `root` (the repository, or a sweep job's folder)."""
        name = run_name(seed, setup)
        return cls(
            model_dir=root / paths.models / fold / name,
            forecasts=root / paths.forecasts / fold / f"{name}.csv",
            metrics=root / paths.fold_metrics / fold / f"{name}.json",
            horizon=root / paths.horizon / fold / f"{name}.csv",
            validation=root / paths.fold_metrics / fold / f"{name}.validation.json",
            validation_horizon=root / paths.horizon / fold / f"{name}.validation.csv",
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
    window: int = 100  # IMU samples per DVL interval (ingest.window): the Kalman filter's propagation step
    export: bool = True  # write model.ts and model.onnx and register the MLflow model (train.export)
    prior_epochs: float | None = None  # nu0 of the mission's own uncertainty scale (evaluation/adaptive.py); None: off


@dataclass(frozen=True)
class Tracking:
    uri: str
    experiment: str
    parent_name: str
    params: dict  # the whole configuration, logged on every run
    dataset: Path | None = None  # the dataset folder: the run's input, its DVC hash the digest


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
    if train_s["imu"].shape[2] < raw_channels(run.model):
        raise ConfigError(
            f"model.levelled needs the levelled acceleration, and the dataset's IMU windows hold "
            f"{train_s['imu'].shape[2]} channels: rerun the dataset stage (dvc repro dataset)"
        )
    logger, run_id, mlflow_client = False, None, None
    if track is not None:
        from lightning.pytorch.loggers import MLFlowLogger

        mlflow_client = tracking.client(track.uri)
        exp_id = tracking.experiment_id(mlflow_client, track.experiment)
        entry = f"{fold.name}/{run.method}/{run.seed}"
        with tracking.store_lock(tracking.tracking_uri(track.uri)):  # the fold's runs side by side: one parent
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
            tags={tracking.ENTRY: entry, **tracking.source_tags()},
        )
        if track.dataset is not None:
            tracking.log_dataset(mlflow_client, run_id, track.dataset)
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
    kf = fold_kalman(samples, run, stats)
    turn = fold_turn(samples, run)
    with one_thread():
        validation, scales, val_long = validation_scores(module, samples, run, val_s, kf, turn)
    if outputs.validation_horizon is not None:
        with atomic_file(outputs.validation_horizon) as f:
            calibrate(val_long, scales, validation["variance_dof"]).to_csv(f, index=False, float_format="%.6f")
    mission = newest_imu(select(samples, samples["mission"] == fold.test), run.imu_len)
    with one_thread():
        residuals = mission_residuals(module, mission, run, kf, turn, validation)
    c, dof = validation.get("residual_variance", {}), validation["variance_dof"]
    table = draw_predictions(module, test_s, run.noise, run.draws, run.draw_seed, run.method, kf, turn)
    table = calibrate(adapt(combined(table, validation), residuals, c, run.prior_epochs), scales, dof)
    with atomic_file(outputs.forecasts) as f:
        table.to_csv(f, index=False, float_format="%.6f")
    metrics = table_metrics(pd.read_csv(outputs.forecasts).drop(columns="draw"))
    write_json(outputs.metrics, metrics)
    curves = None
    with one_thread():
        if outputs.horizon is not None:
            long = horizon_table(
                module, mission, run.horizon_s, run.noise, run.draws, run.draw_seed, run.method, kf, turn
            )
            long = calibrate(adapt(combined(long, validation), residuals, c, run.prior_epochs), scales, dof)
            with atomic_file(outputs.horizon) as f:
                long.to_csv(f, index=False, float_format="%.6f")
            curves = horizon_metrics(pd.read_csv(outputs.horizon), nav_frame=False)
        checks = {"val.rmse_mps": validation["rmse_mps"][run.method]}  # picks the best version
        if outputs.validation is not None:
            write_json(outputs.validation, validation)
        onnx_path = None
        if run.export:
            meta = {"fold": fold.name, "fit_missions": list(fold.fit), "seed": run.seed, "method": run.method}
            meta["uncertainty"] = sigma_meta(scales, validation, run)
            ranges = input_ranges(train_s["imu"], train_s["dvl_past"])
            export_torchscript(module, outputs.model_dir / "model.ts", meta, ranges=ranges)
            onnx_path = export_onnx(module, outputs.model_dir / "model.onnx", meta, ranges=ranges)
            board = {**test_s, "imu": test_s["imu"][:, :, : raw_channels(module.cfg)]}  # what the file takes
            checks.update(export_checks(module, onnx_path, board))
    if track is not None:
        from stbeamsnet.plots import forecast_figure

        tracking.log_metrics(mlflow_client, run_id, metrics, prefix="test.")
        tracking.log_metrics(mlflow_client, run_id, checks)
        if curves is not None:
            tracking.log_curves(mlflow_client, run_id, curves, prefix="horizon.")
        figure = outputs.forecasts.with_suffix(".png")
        forecast_figure(table[table["draw"] == 0].drop(columns="draw"), f"{fold.name} (seed {run.seed})", figure)
        for path, folder in (
            (outputs.forecasts, None),
            (figure, None),
            (outputs.model_dir / "best.ckpt", None),
            (outputs.model_dir / "model.ts" if run.export else None, None),
            (onnx_path, None),
            (outputs.horizon, "horizon"),  # named like the forecasts: a folder of its own
        ):
            if path is not None and path.exists():
                mlflow_client.log_artifact(run_id, str(path), folder)
        figure.unlink(missing_ok=True)
        if run.export:
            register_model(mlflow_client, track, run_id, run, onnx_path, board, checks["val.rmse_mps"])
        mlflow_client.set_terminated(run_id)
    return metrics


def fold_kalman(samples: dict, run: FoldRun, stats: dict) -> KalmanFilter:
    """Return the Kalman filter fitted on the fold's fit missions (their whole IMU windows, every epoch)."""
    fit = select(samples, np.isin(samples["mission"], run.fold.fit))
    period_s = float(np.median(fit["dt_s"])) / run.window
    return fit_kalman(fit, run.noise, stats.get("axes", (1.0, 1.0, 1.0)), run.window, run.horizon_s, period_s)


def fold_turn(samples: dict, run: FoldRun) -> TurnModel | None:
    """Return MA-turn fitted on the fold's fit missions (evaluation/turn.py) for a configured run whose IMU window
    holds two intervals or more; None otherwise (the paper setup's: one interval), and then no combination."""
    if run.method != MODEL or not can_fit(run.imu_len, run.window):
        return None
    return fit_turn(newest_imu(select(samples, np.isin(samples["mission"], run.fold.fit)), run.imu_len), run.window)


def validation_scores(
    module, samples: dict, run: FoldRun, val_s: dict, kf: KalmanFilter, turn: TurnModel | None = None
) -> tuple[dict, dict, pd.DataFrame]:
    """Return the validation missions' scores that choose between configurations: the network's, MA's, the Kalman
    filter's (and MA-turn's) speed RMSE [m/s] at every validation epoch, every method's speed RMSE per step of their
    long outages, the Kalman filter's constants, a configured run's MA-turn slopes and its combinations' weights
    (evaluation/combination.py); and the variance scales and their degrees of freedom (coverage.variance_scales,
    coverage.variance_dof) that calibrate the test forecasts, fitted where run.prior_epochs is set on the outages'
    sigmas at the mission's own level (evaluation/adaptive.py, with the residual variances c the test mission's
    are taken against); and the long-outage table they were fitted on (its sigmas before calibration)."""
    missions = np.isin(samples["mission"], run.fold.val)
    long = newest_imu(select(samples, missions), run.imu_len)
    table = horizon_table(module, long, run.horizon_s, run.noise, run.draws, run.draw_seed, run.method, kf, turn)
    batch = {"imu": val_s["imu"], "dvl_past": val_s["dvl_past"]}
    one_epoch = {
        run.method: forecast(module, val_s["imu"], val_s["dvl_past"]),
        MA: val_s["dvl_past"].mean(axis=1),
        KF: kf(batch),
        **({MA_TURN: turn(batch)} if turn is not None else {}),
    }
    weights = {}
    if run.method == MODEL:  # the combinations: their weights fitted here, their one-epoch scores on the rows they saw
        for name, partner in PARTNERS.items():
            if partner not in one_epoch:  # MA-turn: not with a one-interval IMU window
                continue
            errors = (one_epoch[MODEL] - val_s["target"], one_epoch[partner] - val_s["target"])
            weights[name] = combination_weights(table, errors, name)
            table = combine(table, weights[name], name)
            w = np.asarray(weights[name][0])
            one_epoch[name] = w * one_epoch[MODEL] + (1 - w) * one_epoch[partner]
    if run.prior_epochs is not None:  # each outage's sigmas at its mission's own level before the scales are fitted
        residuals = mission_residuals(module, long, run, kf, turn, {WEIGHT_KEYS[n]: w for n, w in weights.items()})
        c = residual_variance(residuals)
        table = adapt(table, residuals, c, run.prior_epochs)
    curves = horizon_metrics(table, nav_frame=False)
    scales = variance_scales(table)
    rmse = {m: speed_metrics(val_s["target"], v)["rmse"] for m, v in one_epoch.items()}
    scores = {
        "missions": list(run.fold.val),
        "rmse_mps": rmse,
        "horizon": {
            "steps": curves["steps"],
            "outages": curves["outages"],
            "rmse_mps": {m: v["rmse"] for m, v in curves["methods"].items()},
        },
        "kf": kf.as_dict(),
        "variance_scales": scales,
        "variance_dof": variance_dof(table),
    }
    if turn is not None:
        scores["ma_turn"] = turn.as_dict()
    if run.prior_epochs is not None:
        scores["residual_variance"], scores["prior_epochs"] = c, run.prior_epochs
    scores.update({WEIGHT_KEYS[name]: w for name, w in weights.items()})
    return scores, scales, table


def mission_residuals(
    module, mission: dict, run: FoldRun, kf: KalmanFilter, turn: TurnModel | None, validation: dict
) -> pd.DataFrame:
    """Return every method's one-step residuals at the measured epochs of a mission's samples (evaluation/adaptive.py),
    the combinations' by the weights in `validation`; an empty table where run.prior_epochs is None (no adaptation)."""
    if run.prior_epochs is None:
        return pd.DataFrame({"mission": [], "t_s": []})
    weights = {name: validation[key] for name, key in WEIGHT_KEYS.items() if key in validation}
    return one_step_residuals(module, mission, run.noise, run.draw_seed, run.method, kf, turn, weights)


def combined(table: pd.DataFrame, validation: dict) -> pd.DataFrame:
    """Return a configured run's table with the combinations added by the validation missions' weights."""
    for name, key in WEIGHT_KEYS.items():
        if key in validation:
            table = combine(table, validation[key], name)
    return table


def sigma_meta(scales: dict, validation: dict, run: FoldRun) -> dict:
    """Return what the exported files carry to give a forecast's distribution (runtime.OnnxForecast.sigma and
    .dof): the network's scale and degrees of freedom per outage step and axis, and what MA's need, all
    calibrated on the validation missions (evaluation/coverage.py); with the mission's own scale
    (evaluation/adaptive.py), its c and nu0 (runtime.OnnxForecast.mission_ratio)."""
    dofs = validation["variance_dof"]
    adaptive = {}
    if "residual_variance" in validation:
        adaptive = {
            "residual_variance": validation["residual_variance"][run.method],
            "ma_residual_variance": validation["residual_variance"][MA],
            "prior_epochs": validation["prior_epochs"],
        }
    return {
        "sigma_mps": np.sqrt(scales[run.method]).tolist(),
        "dof": dofs[run.method],
        "ma_scale": scales[MA],
        "ma_dof": dofs[MA],
        "dvl_variance": measurement_variance(run.noise).tolist(),
        "meaning": "the forecast is sigma times a Student-t of dof degrees of freedom per axis. sigma_mps[j], "
        "dof[j]: the network's at outage step j (0: the first missing epoch) [m/s], calibrated on the fold's "
        "validation missions; a flagged row (MA) gets sigma sqrt((dvl_variance + var(dvl)) / n * ma_scale[j]) "
        "and ma_dof[j]"
        + (
            "; either times sqrt(rho), rho = (prior_epochs + sum r^2 / residual_variance) / (prior_epochs + N) per "
            "axis over the N one-step residuals r = forecast - measured DVL of the mission so far (MA's: "
            "ma_residual_variance)"
            if adaptive
            else ""
        ),
        **adaptive,
    }


def export_checks(module, onnx_path: Path, test: dict) -> dict[str, float]:
    """Return the largest difference [m/s] between the ONNX file's forecasts (ONNX Runtime) of the test samples
    and the module's (MA where the file's input check flags a row), and the share of test rows flagged."""
    from stbeamsnet.model.runtime import OnnxForecast

    onnx = OnnxForecast(onnx_path, threads=1)
    parts = [
        onnx.forecast_flagged(test["imu"][i : i + 1024], test["dvl_past"][i : i + 1024])
        for i in range(0, len(test["imu"]), 1024)
    ]
    on_file = np.concatenate([v for v, _ in parts]) if parts else np.zeros((0, 3))
    flagged = np.concatenate([f for _, f in parts]) != 0 if parts else np.zeros(0, bool)
    expected = np.where(
        flagged[:, None], test["dvl_past"].mean(axis=1), forecast(module, test["imu"], test["dvl_past"])
    )
    return {
        "export.onnx_max_abs_diff_mps": float(np.abs(on_file - expected).max()) if len(expected) else 0.0,
        "export.flagged_share": float(flagged.mean()) if len(flagged) else 0.0,
    }


def register_model(
    mlflow_client, track: Tracking, run_id: str, run: FoldRun, onnx_path: Path, test: dict, score: float
):
    """Log the fold's MLflow model, register it under the experiment's name, move the best alias (module docstring)."""
    from stbeamsnet.model.serving import log_model

    example = {"imu": test["imu"][:1], "dvl": test["dvl_past"][:1]}
    uri = tracking.tracking_uri(track.uri)
    info = log_model(uri, run_id, onnx_path, example)
    key = tracking.parent_key(track.params)
    tags = {
        "fold": run.fold.name,
        "seed": run.seed,
        "method": run.method,
        "val_rmse_mps": score,
        tracking.PARENT_KEY: key,
    }
    tracking.register(uri, info.model_uri, track.experiment, tags)
    alias = tracking.BEST if run.method == MODEL else f"{tracking.BEST}_{run.method.removeprefix(MODEL + '_')}"
    tracking.set_best_alias(
        mlflow_client, track.experiment, {"method": run.method, tracking.PARENT_KEY: key}, "val_rmse_mps", alias
    )
