"""The evaluate stage: every method's metrics over the folds, seeds and noise draws, and how sure they are.

Each train stage writes one fold x seed: its network's forecasts and the baselines' under every noise
draw. Here the seeds of a fold are put side by side: the ensemble is the mean of their forecasts, and a
network's metrics pool its seeds' rows (all draws). The paper's protocol, draw 0 of the first seed,
stays reported as such. Every method gets a cluster-bootstrap CI of its pooled RMSE and of its
improvement over MA, a Diebold-Mariano test against MA within missions (evaluation.uncertainty), and
statistics whose units are the missions, one improvement over MA each (evaluation.missions).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.errors import InputError
from stbeamsnet.evaluation import uncertainty
from stbeamsnet.evaluation.coverage import uncertain, uncertainty_metrics
from stbeamsnet.evaluation.forecasts import table_metrics
from stbeamsnet.evaluation.horizon import horizon_metrics
from stbeamsnet.evaluation.metrics import speed_errors, speed_metrics
from stbeamsnet.evaluation.missions import across_missions
from stbeamsnet.io import atomic_dir, write_json
from stbeamsnet.names import (
    COMBINED,
    ENSEMBLE,
    KF,
    MA,
    MA_TURN,
    MODEL,
    NETWORKS,
    ORACLE,
    PAPER,
    SEEDED,
    TURNED,
    columns,
    forecast_columns,
    methods_of,
    run_name,
    true_columns,
)

KEYS = ["mission", "t_s", "draw"]  # what identifies a row of a forecasts file


@dataclass(frozen=True)
class EvaluateConfig:
    noise_draws: int = 5  # test DVL noise realisations per outage epoch; draw 0 is the dataset's (the paper's)
    bootstrap: int = 2000  # resamples of every confidence interval
    block_epochs: int = 10  # a fold's CIs resample blocks of this many consecutive outage epochs
    prior_epochs: float | None = 10.0  # nu0 of a mission's own uncertainty scale (evaluation/adaptive.py); None: off


@dataclass(frozen=True)
class Forecasts:
    """Every method's forecasts of one fold's test mission over its noise draws (rows) and training seeds."""

    table: pd.DataFrame  # mission, t_s, draw, the truth, then one forecast per method (a network's first seed)
    seeds: dict[str, np.ndarray]  # network -> (S, R, 3), one forecast per seed


def forecast_file(folder: Path, fold: str, seed: int, setup: str = "configured") -> Path:
    """Return the path of a fold x seed forecasts file written by the train stage."""
    return Path(folder) / fold / f"{run_name(seed, setup)}.csv"


def read_fold(folder: Path, fold: str, seeds: list[int], paper_seeds: list[int]) -> Forecasts:
    """Return a fold's forecasts from its seeds' files; the ensemble is the mean of the seeds' forecasts."""
    files = [(MODEL, forecast_file(folder, fold, s)) for s in seeds]
    files += [(PAPER, forecast_file(folder, fold, s, "paper")) for s in paper_seeds]
    tables = {}
    for method, path in files:
        if not path.exists():
            raise InputError(f"{path}: missing; run the train stage (dvc repro) for fold {fold}")
        tables.setdefault(method, []).append(pd.read_csv(path))
    base = tables[MODEL][0]
    stacked = {}
    for method, group in tables.items():
        for path_table in group:
            if not path_table[KEYS + true_columns()].equals(base[KEYS + true_columns()]):
                raise InputError(
                    f"{folder / fold}: the seeds' forecasts are of different epochs; rerun its train stages"
                )
        for seeded in SEEDED[method]:
            if seeded in methods_of(group[0]):
                stacked[seeded] = np.stack([t[columns(seeded)].to_numpy() for t in group])
    networks = {MODEL: stacked[MODEL][0], ENSEMBLE: stacked[MODEL].mean(axis=0)}
    networks.update({m: stacked[m][0] for m in (COMBINED, TURNED, PAPER) if m in stacked})
    parts = [base[KEYS + true_columns()]]
    parts += [pd.DataFrame(v, columns=columns(m)) for m, v in networks.items()]
    parts += [base[columns(m)] for m in methods_of(base) if m not in SEEDED[MODEL]]
    return Forecasts(pd.concat(parts, axis=1), stacked)


def method_rows(fc: Forecasts, method: str) -> np.ndarray:
    """Return a method's forecasts (S, R, 3): one per seed for a network, one for any other method."""
    return fc.seeds[method] if method in fc.seeds else fc.table[columns(method)].to_numpy()[None]


def pooled_metrics(folds: dict[str, Forecasts], methods: list[str]) -> dict[str, dict]:
    """Return {method: speed metrics} over every row of the folds, a network's seeds one after the other."""
    out = {}
    for m in methods:
        truth, forecast = [], []
        for fc in folds.values():
            rows = method_rows(fc, m)
            truth.append(np.tile(fc.table[true_columns()].to_numpy(), (len(rows), 1)))
            forecast.append(rows.reshape(-1, 3))
        out[m] = speed_metrics(np.concatenate(truth), np.concatenate(forecast))
    return out


def summarise(fold_metrics: dict[str, dict], pooled: dict[str, dict]) -> dict:
    """Return the folds' metrics and the pooled ones with the mean and std over folds of each."""
    overall = {}
    for method, values in pooled.items():
        per_fold = [fold_metrics[f][method] for f in fold_metrics]
        scalar = [k for k, v in values.items() if not isinstance(v, dict)]
        overall[method] = {
            **values,
            "fold_mean": {k: float(np.mean([m[k] for m in per_fold])) for k in scalar},
            "fold_std": {k: float(np.std([m[k] for m in per_fold])) for k in scalar},
        }
    return {"folds": fold_metrics, "overall": overall}


def squared_errors(fc: Forecasts, method: str) -> np.ndarray:
    """Return a method's squared speed errors (S, R) on a fold."""
    truth = fc.table[true_columns()].to_numpy()
    return np.stack([speed_errors(truth, rows) ** 2 for rows in method_rows(fc, method)])


def epoch_losses(fc: Forecasts, method: str) -> np.ndarray:
    """Return a method's squared speed error per outage epoch (E,), the mean over its seeds and noise draws."""
    draws = fc.table["draw"].nunique()
    return squared_errors(fc, method).reshape(-1, draws, len(fc.table) // draws).mean(axis=(0, 1))


def judge(
    errors: dict, cluster: np.ndarray, losses: dict, group: np.ndarray, cfg: EvaluateConfig, rng: np.random.Generator
) -> dict[str, dict]:
    """Return every method's RMSE and improvement over MA with their CIs, its multiple of the oracle's RMSE and
    its Diebold-Mariano test against MA, from squared errors (S, R) by cluster and per-epoch losses by group."""
    out = uncertainty.compare(errors, cluster, MA, cfg.bootstrap, rng)
    floor = out[ORACLE]["rmse"] if ORACLE in out else float("nan")
    for m, values in out.items():
        values.update(uncertainty.diebold_mariano(losses[m], losses[MA], group))
        values["x_oracle"] = values["rmse"] / floor
    return out


def verdict(folds: dict[str, Forecasts], methods: list[str], cfg: EvaluateConfig, seed: int) -> dict:
    """Return, pooled over the missions and per fold, every method's `judge`ment and each seed's pooled RMSE,
    and, but for MA's, the statistics across missions of its per-fold improvements over MA.

    Pooled, a cluster is a mission; within a fold, a block of `cfg.block_epochs` consecutive outage epochs
    (the same block in every noise draw).
    """
    rng = np.random.default_rng([seed, 2])
    errors = {fold: {m: squared_errors(fc, m) for m in methods} for fold, fc in folds.items()}
    losses = {fold: {m: epoch_losses(fc, m) for m in methods} for fold, fc in folds.items()}
    per_fold = {}
    for fold, fc in folds.items():
        draws = fc.table["draw"].nunique()
        blocks = np.tile(uncertainty.blocks(len(fc.table) // draws, cfg.block_epochs), draws)
        single = np.zeros(len(losses[fold][MA]), dtype=int)
        per_fold[fold] = judge(errors[fold], blocks, losses[fold], single, cfg, rng)
    stacked = {m: np.concatenate([errors[f][m] for f in folds], axis=1) for m in methods}
    cluster = np.concatenate([np.full(len(fc.table), i) for i, fc in enumerate(folds.values())])
    group = np.concatenate([np.full(len(losses[f][MA]), i) for i, f in enumerate(folds)])
    overall = judge(
        stacked, cluster, {m: np.concatenate([losses[f][m] for f in folds]) for m in methods}, group, cfg, rng
    )
    for m in methods:
        overall[m]["per_seed_rmse"] = np.sqrt(stacked[m].mean(axis=1)).tolist()
    # Its own generator, so that the draws above stay what they were before these statistics existed.
    flips = np.random.default_rng([seed, 3])
    for m in [m for m in methods if m != MA]:
        gains = np.array([per_fold[f][m]["vs_ma_pct"] for f in folds])
        overall[m]["across_missions"] = across_missions(gains, cfg.bootstrap, flips)
    settings = {
        "ci_level": uncertainty.CI_LEVEL,
        "bootstrap": cfg.bootstrap,
        "noise_draws": cfg.noise_draws,
        "block_epochs": cfg.block_epochs,
        "folds": list(folds),
        "clusters": "missions (pooled), blocks of outage epochs (per fold); a network's seeds on top",
        "dm_units": "outage epochs, within missions",
        "across_missions_units": "test missions, one improvement over MA each",
    }
    return {"overall": overall, "folds": per_fold, "settings": settings}


def evaluate(
    forecasts_dir: Path,
    folds: list[str],
    seeds: list[int],
    paper_seeds: list[int],
    cfg: EvaluateConfig,
    seed: int,
    metrics_path: Path,
    predictions_dir: Path,
    validation_dir: Path | None = None,
) -> dict:
    """Write metrics.json and each fold's predictions table (the paper's protocol: draw 0, a network's first
    seed, the ensemble beside it) from the train stages' forecasts; return the metrics. With `validation_dir`
    (the runs' fold_metrics), metrics.json also holds the validation missions' scores (`validation_summary`)."""
    read = {f: read_fold(forecasts_dir, f, seeds, paper_seeds) for f in folds}
    methods = methods_of(next(iter(read.values())).table)
    fold_metrics = {f: pooled_metrics({f: fc}, methods) for f, fc in read.items()}
    metrics = summarise(fold_metrics, pooled_metrics(read, methods))
    protocol = {f: fc.table[fc.table["draw"] == 0].drop(columns="draw") for f, fc in read.items()}
    paper = summarise(
        {f: table_metrics(t) for f, t in protocol.items()},
        table_metrics(pd.concat(list(protocol.values()), ignore_index=True)),
    )
    metrics["paper_protocol"] = paper
    metrics["verdict"] = verdict(read, methods, cfg, seed)
    metrics["uncertainty"] = uncertainty_metrics(sigma_tables(forecasts_dir, folds, seeds, paper_seeds))
    if validation_dir is not None:  # what a choice between configurations reads, never the figures above
        metrics["validation"] = validation_summary(validation_dir, folds, seeds, paper_seeds)
    with atomic_dir(predictions_dir) as tmp:
        for f, t in protocol.items():
            t.to_csv(tmp / f"{f}.csv", index=False, float_format="%.6f")
    write_json(metrics_path, metrics)
    return metrics


def sigma_tables(folder: Path, folds: list[str], seeds: list[int], paper_seeds: list[int]) -> dict:
    """Return {method: the folds' forecast tables} of the methods that give a standard deviation: a network's every
    seed, any other method's from the first seed's files."""
    out = {}
    for fold in folds:
        files = [(MODEL, forecast_file(folder, fold, s)) for s in seeds]
        files += [(PAPER, forecast_file(folder, fold, s, "paper")) for s in paper_seeds]
        for i, (network, path) in enumerate(files):
            table = pd.read_csv(path)
            for m in uncertain(table):
                if m in SEEDED[network] or (i == 0 and m not in (*SEEDED[MODEL], *SEEDED[PAPER])):
                    out.setdefault(m, []).append(table)
    return out


def validation_summary(folder: Path, folds: list[str], seeds: list[int], paper_seeds: list[int]) -> dict:
    """Return the validation missions' scores, what chooses between configurations: per network and MA, the mean
    one-epoch speed RMSE [m/s] over its folds and seeds, and the speed RMSE per step of their long outages (the
    root of the mean square over the folds' and seeds' values)."""
    runs = [(run_name(s), MODEL) for s in seeds] + [(run_name(s, "paper"), PAPER) for s in paper_seeds]
    one, long, steps, missions = {}, {}, [], set()
    for fold in folds:
        for name, network in runs:
            path = Path(folder) / fold / f"{name}.validation.json"
            if not path.exists():
                raise InputError(f"{path}: missing; run the train stage (dvc repro) for fold {fold}")
            scores = json.loads(path.read_text())
            missions |= set(scores["missions"])
            steps = scores["horizon"]["steps"]
            # The run's network, and MA once per fold and seed: beside the configured model's runs.
            kept = [*SEEDED[MODEL], MA, KF, MA_TURN] if network == MODEL else [network]
            for method in kept:
                if method not in scores["rmse_mps"]:  # KF, COMBINED, MA_TURN: runs scored before they were methods
                    continue
                one.setdefault(method, []).append(scores["rmse_mps"][method])
                long.setdefault(method, []).append(np.square(scores["horizon"]["rmse_mps"][method]))
    return {
        "missions": sorted(missions),
        "steps": steps,
        "methods": {
            m: {"rmse_mps": float(np.mean(one[m])), "horizon_rmse_mps": np.sqrt(np.mean(long[m], axis=0)).tolist()}
            for m in one
        },
    }


def validation_lines(validation: dict) -> list[str]:
    """Return one printed line per method of `validation_summary`: its one-epoch and its last step's RMSE."""
    last = validation["steps"][-1]
    return [
        f"validation {method:18s} rmse {m['rmse_mps']:.4f} m/s, at {last} s {m['horizon_rmse_mps'][-1]:.3f} m/s"
        for method, m in validation["methods"].items()
    ]


def horizon_file(folder: Path, fold: str, seed: int, setup: str = "configured") -> Path:
    """Return the path of a fold x seed long-outage forecasts file written by the train stage."""
    return forecast_file(folder, fold, seed, setup)


def read_horizon(folder: Path, fold: str, seeds: list[int], paper_seeds: list[int]) -> dict[str, pd.DataFrame]:
    """Return {method: long-outage table of that method alone}: a network's seeds stacked with a seed column,
    the ensemble the mean of the seeds' forecasts at every step (each seed fed back its own)."""
    front_columns = None
    per_setup = {}
    for setup, method, group in (("configured", MODEL, seeds), ("paper", PAPER, paper_seeds)):
        tables = []
        for s in group:
            path = horizon_file(folder, fold, s, setup)
            if not path.exists():
                raise InputError(f"{path}: missing; run the train stage (dvc repro) for fold {fold}")
            tables.append(pd.read_csv(path))
        if tables:
            per_setup[method] = tables
    base = per_setup[MODEL][0]
    own = {m: [c for c in forecast_columns(m) if c in base] for m in methods_of(base)}
    front_columns = [c for c in base.columns if c not in sum(own.values(), [])]
    out = {m: base[front_columns + own[m]] for m in methods_of(base) if m not in SEEDED[MODEL]}
    ensemble = np.mean([t[columns(MODEL)].to_numpy() for t in per_setup[MODEL]], axis=0)
    out[ENSEMBLE] = pd.concat([base[front_columns], pd.DataFrame(ensemble, columns=columns(ENSEMBLE))], axis=1)
    for setup, tables in per_setup.items():
        for method in [m for m in SEEDED[setup] if m in methods_of(tables[0])]:
            kept = [c for c in forecast_columns(method) if c in tables[0]]
            out[method] = pd.concat(
                [t[front_columns + kept].assign(seed=i) for i, t in enumerate(tables)], ignore_index=True
            )
    return out


def evaluate_horizon(
    horizon_dir: Path, folds: list[str], seeds: list[int], paper_seeds: list[int], out_path: Path, nav_frame: bool
) -> dict:
    """Write horizon.json from the folds' long-outage forecasts: pooled curves per method, and per fold; return it.

    `nav_frame`: the GT attitude is exact (simulated missions), so the horizontal position error is meaningful.
    """
    read = {f: read_horizon(horizon_dir, f, seeds, paper_seeds) for f in folds}
    first = NETWORKS
    order = [*first] + [m for m in next(iter(read.values())) if m not in first]
    methods = [m for m in order if m in next(iter(read.values()))]
    pooled = {
        m: horizon_metrics(pd.concat([t[m] for t in read.values()], ignore_index=True), nav_frame) for m in methods
    }
    folds_out = {}
    for f, tables in read.items():
        curves = {m: horizon_metrics(tables[m], nav_frame=False) for m in methods}
        folds_out[f] = {
            "outages": curves[MA]["outages"],
            "methods": {m: {"rmse": curves[m]["methods"][m]["rmse"]} for m in methods},
        }
    out = {
        "steps": pooled[MA]["steps"],
        "outages": sum(f["outages"] for f in folds_out.values()),
        "elapsed_s": pooled[MA]["elapsed_s"],
        "methods": {m: pooled[m]["methods"][m] for m in methods},
        "nav_frame": nav_frame,
        "folds": folds_out,
        "uncertainty": uncertainty_metrics(
            {m: [t[m] for t in read.values()] for m in methods if uncertain(next(iter(read.values()))[m])},
            steps=pooled[MA]["steps"],
        ),
    }
    write_json(out_path, out)
    return out
