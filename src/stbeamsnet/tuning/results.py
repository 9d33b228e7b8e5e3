"""The tune stage's outputs: the trials table, the best configuration and its one held-out score,
the importance of each key, the study's figures and summary."""

from __future__ import annotations

import math
import time
from dataclasses import asdict, replace
from pathlib import Path

import optuna
import pandas as pd
import yaml
from optuna.trial import TrialState

from stbeamsnet import tracking
from stbeamsnet.errors import ConfigError, InputError
from stbeamsnet.evaluation.forecasts import draw_predictions, table_metrics
from stbeamsnet.io import atomic_file, read_json, write_json
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.names import MA, MODEL
from stbeamsnet.plots import importance_figure, tuning_history_figure
from stbeamsnet.tuning.runs import PARAMS, RUN, StudyTracking, retried, state_tag
from stbeamsnet.tuning.settings import Objective, TuneConfig, TuningPaths
from stbeamsnet.tuning.space import KEYS, SpaceConfig, view_distributions
from stbeamsnet.tuning.storage import Storage


def trial_counts(study: optuna.Study) -> dict[str, int]:
    """Return how many trials ran, completed, were pruned, failed or were retried."""
    trials = study.get_trials(deepcopy=False)
    count = {s: sum(t.state == s for t in trials) for s in (TrialState.COMPLETE, TrialState.PRUNED, TrialState.FAIL)}
    return {
        "run": sum(count.values()),
        "complete": count[TrialState.COMPLETE],
        "pruned": count[TrialState.PRUNED],
        "failed": count[TrialState.FAIL],
        "retried": len(retried(trials)),
        "running": sum(t.state == TrialState.RUNNING for t in trials),
        "waiting": sum(t.state == TrialState.WAITING for t in trials),
    }


def trials_table(study: optuna.Study) -> pd.DataFrame:
    """Return one row per trial: number, state, value, duration, epochs reported, the parameters, a note."""
    trials = study.get_trials(deepcopy=False)
    retried_as = {n: t.number for t in trials for n in t.system_attrs.get("retry_history", [])[-1:]}
    rows = []
    for t in trials:
        note = ""
        if t.number in retried_as:
            note = f"its heartbeat stopped; retried as trial {retried_as[t.number]}"
        elif "failed_trial" in t.system_attrs:
            note = f"retry of trial {t.system_attrs['failed_trial']}"
        params = t.user_attrs.get(PARAMS, {})
        duration = t.duration.total_seconds() if t.duration is not None else None
        rows.append(
            {
                "number": t.number,
                "state": t.state.name,
                "value": t.value,
                "duration_s": duration,
                "epochs": len(t.intermediate_values),
                **{k: params.get(k) for k in KEYS},
                "note": note,
            }
        )
    return pd.DataFrame(rows, columns=["number", "state", "value", "duration_s", "epochs", *KEYS, "note"])


def best_config(study: optuna.Study, base: ModelConfig) -> tuple[int, float, ModelConfig, float]:
    """Return the best complete trial's number, validation loss, model and learning rate."""
    if not study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        raise ConfigError(
            f"tune: study {study.study_name} has no complete trial; raise tune.n_trials or tune.prune_startup_trials"
        )
    best = study.best_trial
    params = best.user_attrs[PARAMS]
    return best.number, best.value, replace(base, **{k: params[k] for k in KEYS if k != "lr"}), params["lr"]


def score_tuned(objective: Objective, model: ModelConfig, lr: float, test: dict, model_dir: Path) -> dict:
    """Return {method: metrics} on the test outages of `model` trained on the fold with train.* settings."""
    # fit keeps model_dir only when its checkpoints are of this very run, so an interrupted final
    # training resumes and an earlier best configuration is never continued.
    from stbeamsnet.model.training import fit  # Lightning's import: after the stage's checks

    module = fit(
        objective.train,
        objective.val,
        objective.stats,
        model,
        replace(objective.train_cfg, lr=lr),
        objective.seed,
        ckpt_dir=model_dir,
        progress=False,
        noise=objective.noise,
    )
    drawn = draw_predictions(module, test, objective.noise, objective.draws, objective.draw_seed)
    return table_metrics(drawn.drop(columns="draw"))


def check_inputs(paths: TuningPaths, fold: str) -> None:
    """Raise InputError when the train stage's metrics of the fold are missing."""
    if not paths.fold_metrics.exists():
        raise InputError(
            f"{paths.fold_metrics}: missing; run the train stages of fold {fold} first (dvc repro evaluate)"
        )


def heldout(tuned: dict, fold_metrics_path: Path) -> dict:
    """Return the tuned model's, the configured model's and MA's test metrics side by side."""
    configured = read_json(fold_metrics_path)
    ours, theirs = tuned[MA]["rmse"], configured[MA]["rmse"]
    if not math.isclose(ours, theirs, rel_tol=1e-4, abs_tol=1e-6):
        raise InputError(
            f"{fold_metrics_path}: MA rmse {theirs:.6f} differs from {ours:.6f} on this data; "
            "rerun the train stage for this fold"
        )
    return {"tuned": tuned[MODEL], "configured": configured[MODEL], MA: configured[MA]}


def importances(
    study: optuna.Study, space: SpaceConfig, base: ModelConfig, imu_len: int, dvl_len: int, seed: int
) -> dict[str, float]:
    """Return the fANOVA importance of each searched key over the complete trials (needs two or more)."""
    distributions = view_distributions(space, base, imu_len, dvl_len)
    # Rebuilt on fixed distributions: the study's own depend on earlier draws (beta on alpha, h on D).
    view = optuna.create_study(direction="minimize")
    for t in study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)):
        params = {k: t.user_attrs[PARAMS][k] for k in distributions}
        view.add_trial(optuna.trial.create_trial(params=params, distributions=distributions, value=t.value))
    if len(view.trials) < 2:
        raise ValueError(f"parameter importance needs at least 2 complete trials, the study has {len(view.trials)}")
    evaluator = optuna.importance.FanovaImportanceEvaluator(seed=seed)
    return optuna.importance.get_param_importances(view, evaluator=evaluator)


def write_best_params(
    path: Path, study: optuna.Study, number: int, value: float, model: ModelConfig, lr: float, fold: str
) -> None:
    """Write best_params.yaml: the model and learning rate of the best trial, as Hydra overrides too."""
    block = {"model": asdict(model), "train": {"lr": lr}}
    overrides = " ".join([f"model.{k}={v}" for k, v in asdict(model).items()] + [f"train.lr={lr:.6g}"])
    with atomic_file(path) as f:
        f.write(
            f"# Best trial {number} of study {study.study_name}: validation loss {value:.6g} on fold {fold}.\n"
            "# Not applied to conf/; to train with it: python -m pipeline.train <overrides below>\n"
        )
        yaml.safe_dump(
            {**block, "overrides": overrides, "trial": number, "value": float(value), "study": study.study_name},
            f,
            sort_keys=False,
            width=1000,
        )


def finish(
    study: optuna.Study,
    objective: Objective,
    test: dict,
    tune: TuneConfig,
    paths: TuningPaths,
    storage: Storage,
    track: StudyTracking | None,
    started: float,
) -> dict:
    """Train and score the best configuration, write every output of the stage; return the summary."""
    number, value, model, lr = best_config(study, objective.model)
    tuned = score_tuned(objective, model, lr, test, paths.model_dir)
    compared = heldout(tuned, paths.fold_metrics)
    table = trials_table(study)
    with atomic_file(paths.trials) as f:
        table.to_csv(f, index=False)
    write_best_params(paths.best_params, study, number, value, model, lr, tune.fold)
    tuning_history_figure(study, paths.history_figure)
    imu_len, dvl_len = objective.lengths
    try:
        importance = importances(study, tune.space, objective.model, imu_len, dvl_len, objective.seed)
    except Exception as err:  # noqa: BLE001 - too few trials or nothing to explain: a figure says so
        importance = f"no importance: {err}"
    n_complete = len(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)))
    importance_figure(importance, n_complete, paths.importance_figure)
    summary = {
        "study": study.study_name,
        "storage": storage.url,
        "fold": tune.fold,
        "n_trials": tune.n_trials,
        "trials": trial_counts(study),
        "best": {"trial": number, "val_loss": value, "params": {**asdict(model), "lr": lr}},
        "importance": importance,
        "heldout": compared,
        "seconds": {"stage": time.monotonic() - started, "trials_total": float(table["duration_s"].fillna(0).sum())},
    }
    write_json(paths.summary, summary)
    if track is not None:
        sync_tracking(study, track)
        tracking.log_metrics(track.client, track.parent_id, {"best_val_loss": value, "heldout": compared})
        for p in (paths.summary, paths.best_params, paths.trials, paths.history_figure, paths.importance_figure):
            track.client.log_artifact(track.parent_id, str(p))
        track.client.set_terminated(track.parent_id)
    return summary


def sync_tracking(study: optuna.Study, track: StudyTracking) -> None:
    """Close the MLflow runs of trials that ended without their process (killed, then failed here)."""
    for t in study.get_trials(deepcopy=False):
        run_id = t.user_attrs.get(RUN)
        if not run_id or not t.state.is_finished():
            continue
        run = track.client.get_run(run_id)
        if run.info.status == "RUNNING":
            # A retry inherits the user attrs of its failed trial, so only close runs of this trial.
            if run.data.tags.get("mlflow.runName") == f"trial {t.number}":
                track.client.set_tag(run_id, "state", state_tag(t.state))
                track.client.set_terminated(run_id, "FAILED" if t.state == TrialState.FAIL else "FINISHED")
