"""DVC stages `train` (one per fold x seed) and `train_paper` (the paper's setup), and Hydra sweeps:
`python -m pipeline.train -m model.D=32,64`
(`hydra/launcher=joblib` runs the sweep's jobs in parallel processes).

Run by DVC, an entry's outs go to their fixed paths. In a Hydra multirun they go to the job's own folder
under outputs/multirun/, so a sweep never touches the DVC outs, and the job evaluates its own folds.
Each fold x seed writes its network's and the baselines' forecasts under every test noise draw and its test
mission's long-outage forecasts (horizon); the first seed of each fold (train.export) also writes its onboard
model, model.ts and model.onnx.
"""

from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import OmegaConf

from stbeamsnet import tracking
from stbeamsnet.config import job_threads, plain, simulated_missions, to_dataclass
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.samples import load
from stbeamsnet.data.split import read_folds, read_stats
from stbeamsnet.errors import ConfigError, one_line_errors
from stbeamsnet.evaluation.evaluate import EvaluateConfig, evaluate, evaluate_horizon
from stbeamsnet.evaluation.folds import FoldOutputs, FoldRun, Tracking, run_fold
from stbeamsnet.evaluation.horizon import HorizonConfig, check_horizon
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.training import TrainConfig, check_train, exports
from stbeamsnet.names import MODEL, PAPER


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    hydra_cfg = HydraConfig.get()
    sweep = hydra_cfg.mode == RunMode.MULTIRUN
    if sweep:  # jobs side by side (hydra/launcher=joblib) share the cores; logged as the job ran
        cfg.train.threads = job_threads(cfg.train.threads, hydra_cfg.launcher.get("n_jobs"))
    train = to_dataclass(TrainConfig, cfg.train, "train")
    check_train(train)
    paper = train.setup == "paper"
    if paper:  # the paper's model, training settings and seeds, on this run's folds
        model = to_dataclass(ModelConfig, cfg.paper_setup.model, "paper_setup.model")
        settings = {
            **OmegaConf.to_container(cfg.train, resolve=True),
            **cfg.paper_setup.train,
            "seeds": list(cfg.paper_setup.seeds),
        }
        train = to_dataclass(TrainConfig, settings, "paper_setup.train")
        check_train(train)
    else:
        model = to_dataclass(ModelConfig, cfg.model, "model")
    horizon = to_dataclass(HorizonConfig, cfg.horizon, "horizon")
    check_horizon(horizon)
    scoring = to_dataclass(EvaluateConfig, cfg.evaluate, "evaluate")
    noise = to_dataclass(NoiseConfig, cfg.dataset.noise, "dataset.noise")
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
        dataset=Path(cfg.paths.dataset),
    )
    samples = load(Path(cfg.paths.dataset) / "samples.npz")
    seeds = list(train.seeds) if train.seed is None else [train.seed]
    for name in names:
        for seed in seeds:
            run = FoldRun(
                fold=folds[name],
                seed=seed,
                method=PAPER if paper else MODEL,
                model=model,
                train=train,
                noise=noise,
                draws=scoring.noise_draws,
                draw_seed=cfg.seed,
                imu_len=train.imu_intervals * cfg.ingest.window,
                train_on=cfg.dataset.train_on,
                horizon_s=horizon.max_s,
                export=exports(train, seed),
            )
            outputs = FoldOutputs.under(root, cfg.paths, name, seed, train.setup)
            metrics = run_fold(samples, run, read_stats(Path(cfg.paths.split), name), outputs, track)
            print(f"train {name} seed {seed}: " + ", ".join(f"{m} rmse {v['rmse']:.4f}" for m, v in metrics.items()))
    if sweep and not paper:
        evaluate(
            root / cfg.paths.forecasts,
            names,
            seeds,
            [],
            scoring,
            cfg.seed,
            root / cfg.paths.metrics,
            root / cfg.paths.predictions,
        )
        evaluate_horizon(
            root / cfg.paths.horizon,
            names,
            seeds,
            [],
            root / cfg.paths.horizon_metrics,
            nav_frame=simulated_missions(cfg.data.raw_dir, cfg.paths.simulated),
        )


if __name__ == "__main__":
    main()
