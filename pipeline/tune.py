"""DVC stage `tune`: an Optuna study inside one fold's training missions, then its best model scored once.

`python -m pipeline.tune` runs (or continues) the study of `tune.*` until it holds tune.n_trials
complete or pruned trials, trains the best configuration with train.* settings and scores it on the fold's test
mission beside the configured model and MA (from the train stage). `tune.worker=true` starts an extra
process that only runs trials of the same study (see docs/tuning.md).
"""

import logging
import time
from pathlib import Path

import hydra
import optuna

from stbeamsnet import tracking
from stbeamsnet.config import plain, to_dataclass
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.samples import load
from stbeamsnet.data.split import fold_samples, read_folds, read_stats
from stbeamsnet.errors import one_line_errors
from stbeamsnet.evaluation.evaluate import EvaluateConfig
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.settings import TrainConfig, check_train
from stbeamsnet.tuning import results, runs, settings, space
from stbeamsnet.tuning.storage import ensure_default_study_file, open_storage, open_study, study_name


@hydra.main(config_path="../conf", config_name="config", version_base="1.3")
@one_line_errors
def main(cfg) -> None:
    started = time.monotonic()
    tune = to_dataclass(settings.TuneConfig, cfg.tune, "tune")
    settings.check_settings(tune)
    model = to_dataclass(ModelConfig, cfg.model, "model")
    train = to_dataclass(TrainConfig, cfg.train, "train")
    check_train(train)
    noise = to_dataclass(NoiseConfig, cfg.dataset.noise, "dataset.noise")
    draws = to_dataclass(EvaluateConfig, cfg.evaluate, "evaluate").noise_draws
    fold = settings.pick_fold(read_folds(Path(cfg.paths.split)), tune.fold)
    seed = train.seeds[0]  # trials and the held-out score train with the first seed, as its configured model did
    paths = settings.TuningPaths.under(cfg.paths.tuning, cfg.paths.figures, cfg.paths.fold_metrics, fold.name, seed)
    if not tune.worker:
        results.check_inputs(paths, fold.name)
    storage = open_storage(tune.storage, paths.study, tune.heartbeat_s)
    tracking.check_reachable(tracking.tracking_uri(cfg.mlflow.tracking_uri))
    from stbeamsnet.tuning import trials  # Lightning's import, most of the start-up, after the checks above

    samples = load(Path(cfg.paths.dataset) / "samples.npz")
    imu_len = train.imu_intervals * cfg.ingest.window
    train_s, val_s, test_s = fold_samples(samples, fold, cfg.dataset.train_on, imu_len)
    stats = read_stats(Path(cfg.paths.split), fold.name)
    objective = settings.Objective(train_s, val_s, stats, model, train, seed, noise, draws, cfg.seed)
    space.check_space(tune.space, model, *objective.lengths)

    logging.getLogger("lightning.pytorch").setLevel(logging.WARNING)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study, created = open_study(storage, study_name(tune, objective), tune)
    track = runs.open_tracking(cfg.mlflow.tracking_uri, cfg.mlflow.experiment, study, plain(cfg), created)
    print(f"tune: study {study.study_name} in {storage.url}, {trials.counted(study)}/{tune.n_trials} counted")
    ran = trials.run_trials(study, objective, tune, track, wait=not tune.worker)
    if tune.worker:
        print(f"tune: worker ran {ran} trials; {trials.counted(study)}/{tune.n_trials} counted")
        return
    ensure_default_study_file(paths.study)
    summary = results.finish(study, objective, test_s, tune, paths, storage, track, started)
    best, held = summary["best"], summary["heldout"]
    print(
        f"tune: best trial {best['trial']} (val loss {best['val_loss']:.5f}); test rmse tuned "
        f"{held['tuned']['rmse']:.4f}, configured {held['configured']['rmse']:.4f}, ma {held['ma']['rmse']:.4f} m/s "
        f"({summary['seconds']['stage']:.0f} s)"
    )


if __name__ == "__main__":
    main()
