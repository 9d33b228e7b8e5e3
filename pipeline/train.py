"""DVC stage `train` (one per fold) and Hydra sweeps: `python -m pipeline.train -m model.D=32,64`
(`hydra/launcher=joblib` runs the sweep's jobs in parallel processes).

Run by DVC, the fold's outs go to their fixed paths. In a Hydra multirun they go to the job's own
folder under outputs/multirun/, so a sweep never touches the DVC outs. Besides the predictions, each
fold writes its test mission's long-outage forecasts (horizon.*) and its onboard model, model.ts.
"""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode

from stbeamsnet import tracking
from stbeamsnet.config import job_threads, plain, simulated_missions, to_dataclass
from stbeamsnet.data.samples import load
from stbeamsnet.data.split import read_folds, read_stats
from stbeamsnet.errors import ConfigError, one_line_errors
from stbeamsnet.evaluation.evaluate import evaluate, evaluate_horizon
from stbeamsnet.evaluation.folds import FoldOutputs, Tracking, run_fold
from stbeamsnet.evaluation.horizon import HorizonConfig, check_horizon
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.training import TrainConfig


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    hydra_cfg = HydraConfig.get()
    sweep = hydra_cfg.mode == RunMode.MULTIRUN
    if sweep:  # jobs side by side (hydra/launcher=joblib) share the cores; logged as the job ran
        cfg.train.threads = job_threads(cfg.train.threads, hydra_cfg.launcher.get("n_jobs"))
    model = to_dataclass(ModelConfig, cfg.model, "model")
    train = to_dataclass(TrainConfig, cfg.train, "train")
    horizon = to_dataclass(HorizonConfig, cfg.horizon, "horizon")
    check_horizon(horizon)
    if train.fold != "all" and train.fold not in cfg.split.test_missions:
        raise ConfigError(
            f"train.fold: {train.fold} is not in split.test_missions ({', '.join(cfg.split.test_missions)}) nor 'all'"
        )
    tracking.check_reachable(tracking.tracking_uri(cfg.mlflow.tracking_uri))
    folds = read_folds(Path(cfg.paths.split))
    names = list(folds) if train.fold == "all" else [train.fold]
    root = Path(hydra_cfg.runtime.output_dir) if sweep else Path(".")
    overrides = " ".join(hydra_cfg.overrides.task)
    track = Tracking(
        uri=cfg.mlflow.tracking_uri,
        experiment=cfg.mlflow.experiment,
        parent_name=f"sweep {overrides}" if sweep else f"pipeline ({cfg.profile_name})",
        params=plain(cfg),
    )
    samples = load(Path(cfg.paths.dataset) / "samples.npz")
    for name in names:
        outputs = FoldOutputs(
            model_dir=root / cfg.paths.models / name,
            predictions=root / cfg.paths.predictions / f"{name}.csv",
            metrics=root / cfg.paths.fold_metrics / f"{name}.json",
            horizon=root / cfg.paths.horizon / f"{name}.csv",
        )
        metrics = run_fold(
            samples,
            folds[name],
            read_stats(Path(cfg.paths.split), name),
            model,
            train,
            cfg.seed,
            cfg.dataset.train_on,
            outputs,
            track,
            horizon_s=horizon.max_s,
        )
        print(f"train {name}: " + ", ".join(f"{m} rmse {v['rmse']:.4f}" for m, v in metrics.items()))
    if sweep:
        evaluate(root / cfg.paths.predictions, names, root / cfg.paths.metrics)
        evaluate_horizon(
            root / cfg.paths.horizon,
            names,
            root / cfg.paths.horizon_metrics,
            nav_frame=simulated_missions(cfg.data.raw_dir, cfg.paths.simulated),
        )


if __name__ == "__main__":
    main()
