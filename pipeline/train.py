"""DVC stage `train` (every fold, every seed of the configured model and of the paper setup, `train.setup=both`,
`train.jobs` runs side by side) and Hydra sweeps: `python -m pipeline.train -m model.D=32,64`
(`hydra/launcher=joblib` runs the sweep's jobs in parallel processes).

Run by DVC, an entry's outs go to their fixed paths. In a Hydra multirun they go to the job's own folder
under outputs/multirun/, so a sweep never touches the DVC outs, and the job evaluates its own folds.
Each fold x seed writes its network's and the baselines' forecasts under every test noise draw and its test
mission's long-outage forecasts (horizon); the first seed of each fold (train.export) also writes its onboard
model, model.ts and model.onnx.
"""

from dataclasses import replace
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
from stbeamsnet.evaluation.adaptive import check_prior
from stbeamsnet.evaluation.evaluate import EvaluateConfig, evaluate, evaluate_horizon, validation_lines
from stbeamsnet.evaluation.horizon import HorizonConfig, check_horizon
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.settings import TrainConfig, check_train, exports
from stbeamsnet.names import MODEL, PAPER


def setup_config(cfg, setup: str) -> tuple[ModelConfig, TrainConfig]:
    """Return the model and training settings of a setup: configured (model.*, train.*) or paper (paper_setup.*,
    the rest of train.* beside them)."""
    if setup == "configured":
        train = to_dataclass(TrainConfig, cfg.train, "train")
        return to_dataclass(ModelConfig, cfg.model, "model"), train
    settings = {**OmegaConf.to_container(cfg.train, resolve=True), **cfg.paper_setup.train}
    train = to_dataclass(TrainConfig, {**settings, "seeds": list(cfg.paper_setup.seeds)}, "paper_setup.train")
    train = replace(train, seed=None)  # train.seed may name a configured seed only; the caller picks the seeds
    check_train(train)
    return to_dataclass(ModelConfig, cfg.paper_setup.model, "paper_setup.model"), train


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    hydra_cfg = HydraConfig.get()
    sweep = hydra_cfg.mode == RunMode.MULTIRUN
    if sweep:  # jobs side by side (hydra/launcher=joblib) share the cores; logged as the job ran
        cfg.train.threads = job_threads(cfg.train.threads, hydra_cfg.launcher.get("n_jobs"))
        cfg.train.jobs = job_threads(cfg.train.jobs, hydra_cfg.launcher.get("n_jobs"))
    train = to_dataclass(TrainConfig, cfg.train, "train")
    check_train(train)
    setups = ["configured", "paper"] if train.setup == "both" else [train.setup]
    configs = {setup: setup_config(cfg, setup) for setup in setups}
    horizon = to_dataclass(HorizonConfig, cfg.horizon, "horizon")
    check_horizon(horizon)
    scoring = to_dataclass(EvaluateConfig, cfg.evaluate, "evaluate")
    check_prior(scoring.prior_epochs)
    noise = to_dataclass(NoiseConfig, cfg.dataset.noise, "dataset.noise")
    if train.fold != "all" and train.fold not in cfg.split.test_missions:
        raise ConfigError(
            f"train.fold: {train.fold} is not in split.test_missions ({', '.join(cfg.split.test_missions)}) nor 'all'"
        )
    tracking.check_reachable(tracking.tracking_uri(cfg.mlflow.tracking_uri))
    # Lightning's import, most of the start-up, after every check: a bad key fails without paying it.
    from stbeamsnet.evaluation.entries import Entry, run_entries
    from stbeamsnet.evaluation.folds import FoldOutputs, FoldRun, Tracking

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
    chosen = {  # train.seed: the one seed to train, of whichever setup has it
        setup: [s for s in settings.seeds if train.seed in (None, s)] for setup, (_, settings) in configs.items()
    }
    stats = {name: read_stats(Path(cfg.paths.split), name) for name in names}
    entries = []
    # The paper setup first: its Table 1 network is the longest run, and the workers take the runs in order.
    for setup in reversed(setups):
        model, settings = configs[setup]
        for name in names:
            for seed in chosen[setup]:
                run = FoldRun(
                    fold=folds[name],
                    seed=seed,
                    method=PAPER if setup == "paper" else MODEL,
                    model=model,
                    train=settings,
                    noise=noise,
                    draws=scoring.noise_draws,
                    draw_seed=cfg.seed,
                    imu_len=settings.imu_intervals * cfg.ingest.window,
                    train_on=cfg.dataset.train_on,
                    horizon_s=horizon.max_s,
                    window=cfg.ingest.window,
                    export=exports(settings, seed),
                    prior_epochs=scoring.prior_epochs,
                )
                outputs = FoldOutputs.under(root, cfg.paths, name, seed, setup)
                entries.append(Entry(run, stats[name], outputs, track))
    for entry, metrics in zip(entries, run_entries(samples, entries, train.jobs)):
        run = entry.run
        print(
            f"train {run.fold.name} {run.method} seed {run.seed}: "
            + ", ".join(f"{m} rmse {v['rmse']:.4f}" for m, v in metrics.items())
        )
    seeds, paper_seeds = chosen.get("configured", []), chosen.get("paper", [])
    if sweep and seeds:
        metrics = evaluate(
            root / cfg.paths.forecasts,
            names,
            seeds,
            paper_seeds,
            scoring,
            cfg.seed,
            root / cfg.paths.metrics,
            root / cfg.paths.predictions,
            root / cfg.paths.fold_metrics,  # validation: what compares the sweep's jobs
        )
        for line in validation_lines(metrics["validation"]):
            print(f"train: {overrides}: {line}")
        evaluate_horizon(
            root / cfg.paths.horizon,
            names,
            seeds,
            paper_seeds,
            root / cfg.paths.horizon_metrics,
            nav_frame=simulated_missions(cfg.data.raw_dir, cfg.paths.simulated),
        )


if __name__ == "__main__":
    main()
