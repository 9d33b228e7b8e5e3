"""Print how a mission's own one-step errors before an outage would widen or narrow its intervals, validation only.

    python benchmarks/mission_scale_screen.py [project]    # default: this repository, after `dvc repro`

A fold's variance scales come from one validation mission, and missions differ (docs/navigation.md). The train
stage multiplies each outage's sigmas by the root of its mission's own variance ratio rho, from the one-step
residuals before it, shrunk towards 1 by a prior worth nu0 epochs (evaluation/adaptive.py, evaluate.prior_epochs).
Here each fold's validation table, adapted with its own residuals, is calibrated (coverage.py: a variance scale and
Student-t per step and axis) and scored on every other fold's adapted table, as calibration_screen.py does, for
several nu0 ("off": no adaptation). The first seed's models. Printed: 68.27 / 95.45 % coverage [%] at a few steps,
pooled over axes and pairs, and "miss": the mean over those steps of the larger distance of the two from nominal
[points], what evaluate.prior_epochs is chosen by. No test mission is read.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from calibration_screen import SHOWN, pair_coverage
from partner_screen import validation_tables

from stbeamsnet.config import load_params
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.samples import load, select
from stbeamsnet.data.split import newest_imu, read_folds
from stbeamsnet.evaluation.adaptive import adapt, one_step_residuals, residual_variance
from stbeamsnet.evaluation.combination import WEIGHT_KEYS
from stbeamsnet.evaluation.coverage import LEVELS, uncertain
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.io import read_json
from stbeamsnet.model.training import load_module
from stbeamsnet.names import MODEL, label, run_name

PRIORS = (None, 300.0, 100.0, 30.0, 10.0, 3.0)  # nu0 [epochs]; None: no adaptation


def fold_residuals(root: Path, params: dict, seed: int, noise: NoiseConfig) -> dict[str, pd.DataFrame]:
    """Return per fold every method's one-step residuals at the measured epochs of its validation mission, as the
    train stage computes them (evaluation/adaptive.py)."""
    paths = params["paths"]
    samples = load(root / paths["dataset"] / "samples.npz")
    out = {}
    for name, fold in read_folds(root / paths["split"]).items():
        module = load_module(root / paths["models"] / name / run_name(seed) / "best.ckpt")
        scores = read_json(root / paths["fold_metrics"] / name / f"{run_name(seed)}.validation.json")
        kf, turn = KalmanFilter.from_dict(scores["kf"]), TurnModel.from_dict(scores["ma_turn"])
        val = newest_imu(select(samples, np.isin(samples["mission"], fold.val)), module.hparams.imu_len)
        weights = {combo: scores[key] for combo, key in WEIGHT_KEYS.items()}
        out[name] = one_step_residuals(module, val, noise, params["seed"], MODEL, kf, turn, weights)
        print(f"{name}: {len(out[name])} one-step residuals", flush=True)
    return out


def prior_name(nu0: float | None) -> str:
    return "off" if nu0 is None else f"{nu0:g}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    args = parser.parse_args()
    params = load_params(args.project / "params.yaml")
    noise = NoiseConfig(**params["dataset"]["noise"])
    seed = params["train"]["seeds"][0]
    table = validation_tables(args.project, params, seed, noise, params["evaluate"]["noise_draws"])
    residuals = fold_residuals(args.project, params, seed, noise)
    folds = {f: rows.reset_index(drop=True) for f, rows in table.groupby("fold", sort=False)}
    methods = uncertain(table)  # every method whose sigmas the train stage rescales
    steps = [s for s in SHOWN if s <= table["step"].max()]
    print("\n| method | nu0 | " + " | ".join(f"step {s}" for s in steps) + " | miss |")
    print("|---|---:|" + "---|" * len(steps) + "---:|")
    nominal = 100 * np.asarray(LEVELS)
    misses = {nu0: [] for nu0 in PRIORS}
    for method in methods:
        for nu0 in PRIORS:
            pairs = []
            for a in folds:
                c = residual_variance(residuals[a])
                fitted = adapt(folds[a], residuals[a], c, nu0)
                for b in folds:
                    if a != b:
                        pairs.append(pair_coverage(fitted, adapt(folds[b], residuals[b], c, nu0), method, True))
            means = {s: np.mean([p[s] for p in pairs], axis=0) for s in steps}
            cells = " | ".join(f"{means[s][0]:.1f} / {means[s][1]:.1f}" for s in steps)
            miss = float(np.mean([np.abs(means[s] - nominal).max() for s in steps]))
            misses[nu0].append(miss)
            print(f"| {label(method)} | {prior_name(nu0)} | {cells} | {miss:.2f} |", flush=True)
    print("\nmean miss over the methods: " + ", ".join(f"{prior_name(k)} {np.mean(v):.2f}" for k, v in misses.items()))


if __name__ == "__main__":
    main()
