"""The hold-out: simulated missions that no choice has seen, and the frozen configuration's score on them, once.

Every setting of the configuration was kept or dropped on the figures of the folds (split.test_missions), so
those figures are optimistic by however much the choosing fitted their missions. The hold-out draws fresh
missions from the same simulator (simulate.*) with a seed of its own, holdout.seed (in a section of
its own, not simulate.*, so that the simulate stage's params, and every stage after it,
stay as they are), builds their samples as the ingest and dataset stages do, and scores the models the train
stages already wrote, with what each configured run fitted beside it (its validation scores: the Kalman
filter's constants, MA-turn's slopes and ST-BeamsNet + MA-turn's weights). A hold-out mission chooses nothing:
the IMU axes' signs are the ones the development missions chose (the dataset stage's summary.json), each model
brings its own normalisation, and the noise of the hold-out's DVL vectors and of its test draws comes from
holdout.seed alone.

It scores the long outages too, cut as the train stage cuts a test mission's (horizon.max_s epochs, one starting
every max_s + n epochs) and forecast recursively by every method: the long-outage levers were chosen on the folds
as well, and it is there that the folds' figures carried over least to missions never seen.

The rule: a new holdout.seed for every new configuration; never tune on it. `run_holdout` refuses a seed that
already scored other models (the previous holdout.out_json, by the models' hash); the same models scored
again give the same bytes.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, make_dataset
from stbeamsnet.data.ingest import IngestConfig, ingest
from stbeamsnet.data.samples import load, select
from stbeamsnet.data.sensors import write_missions
from stbeamsnet.data.simulate import SimConfig
from stbeamsnet.data.split import newest_imu
from stbeamsnet.errors import ConfigError, InputError
from stbeamsnet.evaluation.adaptive import adapt, one_step_residuals
from stbeamsnet.evaluation.baselines import BASELINES
from stbeamsnet.evaluation.combination import WEIGHT_KEYS, combine
from stbeamsnet.evaluation.coverage import calibrate
from stbeamsnet.evaluation.forecasts import horizon_table, network, noise_draws
from stbeamsnet.evaluation.horizon import oracle
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.holdout_scores import (
    coverage_scores,
    fold_coverage,
    fold_figures,
    fold_horizon,
    fold_navigation,
    fold_nees_scales,
    horizon_scores,
    navigation_scores,
    score,
)
from stbeamsnet.io import atomic_dir, atomic_file, read_json, write_json
from stbeamsnet.names import (
    ENSEMBLE,
    KF,
    MA,
    MA_TURN,
    MODEL,
    ORACLE,
    PAPER,
    PARTNERS,
    columns,
    forecast_columns,
    methods_of,
    run_name,
)
from stbeamsnet.navigation.outages import (
    AS_STAMPED,
    NavigateConfig,
    check_navigate,
    fold_offsets,
    offsets_without,
)
from stbeamsnet.recursion import outage_steps, recursive_forecast
from stbeamsnet.reporting.holdout import RULE, markdown

PREFIX = "Holdout"  # the hold-out's missions are Holdout1..N, never a development mission's TrajectoryK


@dataclass(frozen=True)
class HoldoutConfig:
    seed: int = 3047  # the hold-out's simulate seed: a fresh seed for every new configuration; never tuned on
    n_missions: int = 9
    dir: str = "data/holdout"  # raw/ (the simulator's TrajectoryK layout), ingested/ and dataset/ (HoldoutK)
    out_md: str = "reports/holdout.md"
    out_json: str = "reports/holdout.json"


@dataclass(frozen=True)
class Development:
    """What the folds chose and trained, where run_holdout finds it."""

    seed: int  # the configuration's seed (its missions and their noise); the hold-out's must differ
    dataset_dir: Path  # the dataset stage's out: summary.json holds the IMU axes' signs the missions chose
    models_dir: Path  # <fold>/seed<s>/best.ckpt and <fold>/paper_seed<s>/best.ckpt
    folds: tuple[str, ...]
    seeds: tuple[int, ...]
    paper_seeds: tuple[int, ...] = ()
    metrics: Path | None = None  # the evaluate stage's metrics.json: the folds' own figures, shown beside
    horizon_metrics: Path | None = None  # its horizon.json: the folds' long-outage figures, shown beside
    navigation: Path | None = None  # the navigate stage's navigation.json: the folds' EKF figures, shown beside
    validation_dir: Path | None = None  # fold_metrics: <fold>/seed<s>.validation.json, the kf and combination fits
    ingested_dir: Path | None = None  # the ingested missions, whose GT clock offsets the hold-out's GT is read at


def check_holdout(cfg: HoldoutConfig, dev_seed: int) -> None:
    """Raise ConfigError naming the holdout key that cannot give missions no choice has seen."""
    if cfg.n_missions < 1:
        raise ConfigError(f"holdout.n_missions must be >= 1, got {cfg.n_missions}")
    if cfg.seed == dev_seed:
        raise ConfigError(f"holdout.seed={cfg.seed} is the configuration's seed: it would redraw the folds' missions")


def checkpoint(models_dir: Path, fold: str, seed: int, setup: str = "configured") -> Path:
    """Return the best checkpoint of one fold x seed, where the train stage writes it (FoldOutputs.under)."""
    return Path(models_dir) / fold / run_name(seed, setup) / "best.ckpt"


def trained_models(dev: Development) -> list[tuple[str, str, Path]]:
    """Return (method, '<fold>/<seed name>', checkpoint) of every trained model, or raise InputError naming the
    first one missing."""
    out = []
    for method, setup, seeds in ((MODEL, "configured", dev.seeds), (PAPER, "paper", dev.paper_seeds)):
        for fold in dev.folds:
            for seed in seeds:
                path = checkpoint(dev.models_dir, fold, seed, setup)
                if not path.is_file():
                    raise InputError(
                        f"{path}: missing trained model ({method}, fold {fold}, seed {seed}); run `dvc repro` first"
                    )
                out.append((method, f"{fold}/{path.parent.name}", path))
    return out


def fitted_beside(dev: Development, models: list[tuple[str, str, Path]]) -> list[dict | None]:
    """Return per model the validation scores its run wrote (a configured one's, with dev.validation_dir), or None;
    raise InputError naming a missing one."""
    out = []
    for method, name, _ in models:
        if method != MODEL or dev.validation_dir is None:
            out.append(None)
            continue
        path = Path(dev.validation_dir) / f"{name}.validation.json"
        if not path.is_file():
            raise InputError(f"{path}: missing validation scores of {name}; run `dvc repro` first")
        scores = read_json(path)
        if not {"kf", "ma_turn", *WEIGHT_KEYS.values(), "variance_scales", "variance_dof"} <= set(scores):
            raise InputError(
                f"{path}: no Kalman filter, MA-turn, combination fit, variance scales or their degrees of freedom: "
                "written by an older train stage"
            )
        out.append(scores)
    return out


def models_hash(modules: list) -> str:
    """Return the SHA-256 of every module's weights and buffers (its normalisation too), in order."""
    h = hashlib.sha256()
    for module in modules:
        for name, tensor in module.state_dict().items():
            h.update(name.encode())
            h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def development_axes(dataset_dir: Path, dataset: DatasetConfig, outage: OutageConfig, seed: int, window: int):
    """Return the IMU axes' signs the development missions chose, after checking that the dataset stage's summary
    was written with this configuration."""
    path = Path(dataset_dir) / "summary.json"
    if not path.is_file():
        raise InputError(f"{path}: missing; run `dvc repro` first")
    summary = read_json(path)
    now = json.loads(json.dumps({"dataset": asdict(dataset), "outage": asdict(outage), "seed": seed, "window": window}))
    for key, value in now.items():
        if summary.get(key) != value:
            raise InputError(f"{path}: written with another {key} than this configuration's; run `dvc repro` first")
    if "levelling_axes" not in summary:
        raise InputError(f"{path}: no levelling_axes, written by an older dataset stage; run `dvc repro` first")
    return tuple(float(s) for s in summary["levelling_axes"])


def build_holdout(
    cfg: HoldoutConfig,
    sim: SimConfig,
    ingest_cfg: IngestConfig,
    dataset: DatasetConfig,
    outage: OutageConfig,
    axes: tuple[float, ...],
) -> dict:
    """Return the summary of the hold-out's dataset after writing holdout.dir: the simulate, ingest and dataset
    stages' outs for cfg.n_missions missions of seed cfg.seed, named HoldoutK, levelled with `axes`."""
    given = replace(dataset, levelling=replace(dataset.levelling, axes=tuple(int(s) for s in axes)))  # chooses nothing
    with atomic_dir(Path(cfg.dir)) as tmp:
        write_missions(replace(sim, n_missions=cfg.n_missions), seed=cfg.seed, out_dir=tmp / "raw")
        ingest(tmp / "raw", tmp / "ingested", ingest_cfg)
        for k in range(1, cfg.n_missions + 1):  # the raw layout's names are the development missions'
            (tmp / "ingested" / f"Trajectory{k}.parquet").rename(tmp / "ingested" / f"{PREFIX}{k}.parquet")
        return make_dataset(
            tmp / "ingested", tmp / "dataset", given, outage, cfg.seed, ingest_cfg.window, ingest_cfg.imu_rate_hz
        )


def forecast_all(
    samples: dict, modules: list[tuple[str, object]], noise, draws: int, seed: int, progress=False, fits=None
):
    """Return the scored samples (the outage epochs) under draw 0 and {method: forecasts (K, D, N, 3)}: K models
    (1 for the ensemble, the baselines and the oracle), D noise draws of seed `seed`, N outage epochs. With `fits`
    (fitted_beside's, per module), each configured run's Kalman filter, MA-turn and ST-BeamsNet + MA-turn too."""
    from tqdm import tqdm

    test = select(samples, samples["is_outage"])
    step = outage_steps(test["mission"], test["epoch"])
    drawn = noise_draws(test, noise, draws, seed)
    nets: dict[str, list] = {}
    for method, module in tqdm(modules, desc="holdout: models", disable=not progress):
        cut = [newest_imu(d, module.hparams.imu_len) for d in drawn]  # the IMU the model was trained to see
        f = network(module)
        nets.setdefault(method, []).append([recursive_forecast(f, d["imu"], d["dvl_past"], step) for d in cut])
    out = {m: np.asarray(v) for m, v in nets.items()}
    out = {MODEL: out[MODEL], ENSEMBLE: out[MODEL].mean(axis=0, keepdims=True), **out}  # the networks first
    fixed = [{**BASELINES, ORACLE: oracle(d, step)} for d in drawn]  # the oracle reads each draw's own noise
    for method in fixed[0]:
        out[method] = np.asarray(
            [[recursive_forecast(f[method], d["imu"], d["dvl_past"], step) for f, d in zip(fixed, drawn)]]
        )
    fitted = [(f, module) for f, (m, module) in zip(fits or [None] * len(modules), modules) if f is not None]
    if fitted:
        kf, turn, combined = [], [], {name: [] for name in PARTNERS}
        for (scores, module), v in zip(fitted, out[MODEL]):  # out[MODEL]: the configured modules, in order
            cut = [newest_imu(d, module.hparams.imu_len) for d in drawn]
            kf.append(
                [recursive_forecast(KalmanFilter.from_dict(scores["kf"]), d["imu"], d["dvl_past"], step) for d in cut]
            )
            f = TurnModel.from_dict(scores["ma_turn"])
            turn.append(np.asarray([recursive_forecast(f, d["imu"], d["dvl_past"], step) for d in cut]))
            partner = {MA: out[MA][0], MA_TURN: turn[-1]}
            for name, key in WEIGHT_KEYS.items():
                w = np.asarray(scores[key])[np.minimum(step, len(scores[key]) - 1)]  # step: 0 at an outage's first
                combined[name].append(w * v + (1 - w) * partner[PARTNERS[name]])
        combos = {name: np.asarray(v) for name, v in combined.items()}
        out = {**{m: out[m] for m in (MODEL, ENSEMBLE)}, **combos, **out, KF: np.asarray(kf), MA_TURN: np.asarray(turn)}
    return test, out


def one_method(table: pd.DataFrame, method: str) -> pd.DataFrame:
    """Return a long-outage table's rows with their outage, step, interval and truth, and one method's forecast."""
    forecasts = {c for m in methods_of(table) for c in forecast_columns(m)}
    return table[[c for c in table.columns if c not in forecasts] + columns(method)]


def horizon_all(
    samples: dict,
    modules: list[tuple[str, object]],
    noise,
    draws: int,
    seed: int,
    max_s: int,
    fits=None,
    progress: bool = False,
) -> tuple[dict[str, pd.DataFrame], list[tuple[pd.DataFrame, KalmanFilter]]]:
    """Return {method: its long-outage table}: the outages of max_s epochs of every hold-out mission (cut as the
    train stage cuts a test mission's), forecast recursively under `draws` noise draws of `seed`. A network's models
    follow one another (a `seed` column numbers the models); the ensemble is the mean of the configured models'
    forecasts at every step, each fed back its own; the baselines and the oracle come once; with `fits`
    (fitted_beside's, per module) each configured run's Kalman filter, MA-turn and ST-BeamsNet + MA-turn come with
    what it fitted.
    Beside it, each configured run's whole table and filter: every method's forecast with its standard deviation
    at the mission's own level (evaluation/adaptive.py, where the run adapted its own) and calibrated on the run's
    validation missions, as the train stage writes a test mission's (navigation_scores)."""
    from tqdm import tqdm

    tables: dict[str, list[pd.DataFrame]] = {}
    whole: list[tuple[pd.DataFrame, KalmanFilter]] = []
    runs = tqdm(list(zip(modules, fits or [None] * len(modules))), desc="holdout: long outages", disable=not progress)
    for i, ((method, module), scores) in enumerate(runs):
        long = newest_imu(samples, module.hparams.imu_len)
        kf = KalmanFilter.from_dict(scores["kf"]) if scores is not None else None
        turn = TurnModel.from_dict(scores["ma_turn"]) if scores is not None else None
        table = horizon_table(module, long, max_s, noise, draws, seed, method, kf, turn)
        if scores is not None:
            for name in PARTNERS:
                table = combine(table, scores[WEIGHT_KEYS[name]], name)
            if "prior_epochs" in scores:  # each mission's own level first, as the train stage adapts a test mission's
                weights = {name: scores[WEIGHT_KEYS[name]] for name in PARTNERS}
                residuals = one_step_residuals(module, long, noise, seed, method, kf, turn, weights)
                table = adapt(table, residuals, scores["residual_variance"], scores["prior_epochs"])
            table = calibrate(table, scores["variance_scales"], scores["variance_dof"])
            whole.append((table, kf))
        kept = [method, *PARTNERS, KF, MA_TURN] if scores is not None else [method]
        if not tables:  # what no model changes: the baselines' and the oracle's forecasts, from the first model's
            kept += [*BASELINES, ORACLE]
        for m in kept:
            tables.setdefault(m, []).append(one_method(table, m).assign(seed=i))
    nets = tables[MODEL]
    mean = np.mean([t[columns(MODEL)].to_numpy() for t in nets], axis=0)
    ensemble = nets[0].drop(columns=columns(MODEL)).assign(**dict(zip(columns(ENSEMBLE), mean.T)))
    order = [MODEL, ENSEMBLE, *(m for m in tables if m != MODEL)]
    return {m: ensemble if m == ENSEMBLE else pd.concat(tables[m], ignore_index=True) for m in order}, whole


def run_holdout(
    cfg: HoldoutConfig,
    dev: Development,
    sim: SimConfig,
    ingest_cfg: IngestConfig,
    dataset: DatasetConfig,
    outage: OutageConfig,
    draws: int,
    resamples: int,
    commit: str,
    threads: int | None = None,
    progress: bool = False,
    *,
    max_s: int,
    navigate: NavigateConfig,
) -> dict:
    """Return the hold-out's scores after writing holdout.dir, holdout.out_json and holdout.out_md; `threads`: torch's
    (None: as it is); `max_s`: the long outages' length (horizon.max_s); `navigate`: the outage lengths navigated and
    the GT clock offsets searched, on the development missions (navigate.*)."""
    check_holdout(cfg, dev.seed)
    check_navigate(navigate, max_s)
    axes = development_axes(dev.dataset_dir, dataset, outage, dev.seed, ingest_cfg.window)
    models = trained_models(dev)
    import torch

    from stbeamsnet.model.training import load_module  # Lightning's import: 4 s, after the checks

    if threads is not None:
        torch.set_num_threads(threads)
    modules = [load_module(path) for _, _, path in models]
    fits = fitted_beside(dev, models)
    digest = models_hash(modules)
    out_json = Path(cfg.out_json)
    if out_json.is_file():
        before = read_json(out_json)
        if before.get("seed") == cfg.seed and before.get("models_sha256") != digest:
            raise ConfigError(
                f"holdout.seed={cfg.seed} already scored other models ({out_json}): a new configuration takes a new "
                "holdout.seed, never the one it was compared on"
            )
    summary = build_holdout(cfg, sim, ingest_cfg, dataset, outage, axes)
    samples = load(Path(cfg.dir) / "dataset" / "samples.npz")
    test, forecasts = forecast_all(
        samples,
        [(m, module) for (m, _, _), module in zip(models, modules)],
        dataset.noise,
        draws,
        cfg.seed,
        progress,
        fits,
    )
    methods = score(test, forecasts, resamples, np.random.default_rng([cfg.seed, 3]))
    named = [(m, module) for (m, _, _), module in zip(models, modules)]
    tables, runs = horizon_all(samples, named, dataset.noise, draws, cfg.seed, max_s, fits, progress)
    horizon = horizon_scores(tables)
    horizon["folds"] = fold_horizon(dev.horizon_metrics)  # for comparison only
    shown = [s for s in dict.fromkeys([1, 10, 30, max_s]) if s <= max_s]
    coverage = {"methods": coverage_scores(runs, shown), "folds": fold_coverage(dev.horizon_metrics), "steps": shown}
    offsets, clocks = AS_STAMPED, None
    if dev.ingested_dir is not None:  # every development mission; none is the hold-out's
        bound = navigate.max_clock_offset_s
        offsets, clocks = offsets_without(fold_offsets(dev.ingested_dir, bound), "", bound)
    run_folds = [name.split("/")[0] for (_, name, _), f in zip(models, fits) if f is not None]  # horizon_all's runs
    scales = fold_nees_scales(dev.navigation, run_folds)
    ingested = Path(cfg.dir) / "ingested"
    navigation = navigation_scores(runs, samples, ingested, navigate.outage_s, offsets, scales, navigate.adaptive)
    navigation["gt_clock"] = clocks
    navigation["nees_calibrated"] = scales is not None  # the folds' position covariance scales, when navigation.json
    navigation["folds"] = fold_navigation(dev.navigation)  # for comparison only
    result = {
        "rule": RULE,
        "seed": cfg.seed,
        "commit": commit,
        "missions": {m["mission"]: {"outage_epochs": m["outage_epochs"]} for m in summary["missions"]},
        "noise_draws": draws,
        "levelling_axes": list(axes),
        "models": {m: [name for mm, name, _ in models if mm == m] for m in dict.fromkeys(m for m, _, _ in models)},
        "models_sha256": digest,
        "methods": methods,
        "folds": fold_figures(dev.metrics),  # the folds that shaped the configuration, for comparison only
        "horizon": horizon,
        "coverage": coverage,
        "navigation": navigation,
    }
    write_json(out_json, result)
    with atomic_file(Path(cfg.out_md)) as f:
        f.write(markdown(result))
    return result
