"""Print how a mission's own one-step errors before an outage would widen or narrow its intervals, validation only.

    python benchmarks/mission_scale_screen.py [project]    # default: this repository, after `dvc repro`

A fold's variance scales come from one validation mission, and missions differ: on the nine real logs the log of a
method's scale at one step varies from mission to mission far more than its sampling explains, and a mission's
scale at the first missing epoch follows its scale later on. While the DVL is measured the vehicle can see how
well each method forecasts it: the one-step residual r = v_forecast - v_measured at every epoch before an outage.
Here each outage's sigma (every step) is multiplied by sqrt(rho) per axis,

    rho = (nu0 + sum r^2 / c) / (nu0 + N),

N the epochs of its mission before it, c the mean r^2 over the fitted fold's validation mission, nu0 the weight
of the prior rho = 1 (nu0 = inf: no adaptation, as the train stage calibrates). Each fold's adapted validation
table is calibrated (coverage.py: a variance scale and Student-t per step and axis) and scored on every other
fold's, as calibration_screen.py does. The first seed's models; the measured vectors are the unit under test's
draws of the clean ones. Printed: 68.27 / 95.45 % coverage [%] at a few steps, pooled over axes and pairs.
No test mission is read.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from calibration_screen import SHOWN, pair_coverage
from partner_screen import validation_tables

from stbeamsnet.config import load_params
from stbeamsnet.data.beams import NoiseConfig, unit_under_test
from stbeamsnet.data.dataset import draw_rng
from stbeamsnet.data.samples import load, select
from stbeamsnet.data.split import newest_imu, read_folds
from stbeamsnet.evaluation.forecasts import method_runs
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.io import read_json
from stbeamsnet.model.training import load_module
from stbeamsnet.names import COMBINED, MA, MODEL, ORACLE, PARTNERS, TURNED, columns, label, run_name, std_columns

PRIORS = (np.inf, 300.0, 100.0, 30.0, 10.0)  # nu0 [epochs]


def one_step_residuals(root: Path, params: dict, seed: int, noise: NoiseConfig) -> dict[str, pd.DataFrame]:
    """Return per fold every method's one-step residual r (N, 3 per method) at every epoch of its validation
    mission, with the epoch's t_s: the forecast from the measured past vectors against a measured vector."""
    paths = params["paths"]
    samples = load(root / paths["dataset"] / "samples.npz")
    out = {}
    for name, fold in read_folds(root / paths["split"]).items():
        module = load_module(root / paths["models"] / name / run_name(seed) / "best.ckpt")
        scores = read_json(root / paths["fold_metrics"] / name / f"{run_name(seed)}.validation.json")
        kf, turn = KalmanFilter.from_dict(scores["kf"]), TurnModel.from_dict(scores["ma_turn"])
        val = newest_imu(select(samples, np.isin(samples["mission"], fold.val)), module.hparams.imu_len)
        forecasts, _ = method_runs(module, val, np.zeros(len(val["t_s"]), int), MODEL, kf, noise, turn)
        measured = unit_under_test(np.asarray(val["target"], np.float64), noise, draw_rng(params["seed"], name, 99))
        for combo, key in ((COMBINED, "combination_weights"), (TURNED, "turn_weights")):
            w = scores[key][0][0]  # step 1's weight
            forecasts[combo] = w * forecasts[MODEL] + (1 - w) * forecasts[PARTNERS[combo]]
        table = {"mission": val["mission"], "t_s": val["t_s"]}
        for m, v in forecasts.items():
            if m != ORACLE:
                table.update({c: (v - measured)[:, i] for i, c in enumerate(columns(m))})
        out[name] = pd.DataFrame(table)
        print(f"{name}: {len(val['t_s'])} one-step residuals", flush=True)
    return out


def adapted(table: pd.DataFrame, residuals: pd.DataFrame, c: dict[str, np.ndarray], nu0: float) -> pd.DataFrame:
    """Return the long-outage table with every method's sigma times sqrt(rho) of its outage (module docstring)."""
    if not np.isfinite(nu0):
        return table
    table = table.copy()
    start = table.groupby(["mission", "outage", "draw"])["t_s"].transform("min").to_numpy()
    t = residuals["t_s"].to_numpy()
    for m, c_m in c.items():
        if not set(std_columns(m)) <= set(table.columns):
            continue
        r2 = residuals[columns(m)].to_numpy() ** 2 / c_m  # (N, 3)
        cum = np.vstack([np.zeros(3), np.cumsum(r2, axis=0)])
        before = np.searchsorted(t, start, side="left")  # epochs of the mission before the outage
        rho = (nu0 + cum[before]) / (nu0 + before[:, None])
        table[std_columns(m)] = table[std_columns(m)].to_numpy() * np.sqrt(rho)
    return table


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    args = parser.parse_args()
    params = load_params(args.project / "params.yaml")
    noise = NoiseConfig(**params["dataset"]["noise"])
    seed = params["train"]["seeds"][0]
    table = validation_tables(args.project, params, seed, noise, params["evaluate"]["noise_draws"])
    residuals = one_step_residuals(args.project, params, seed, noise)
    folds = {f: rows.reset_index(drop=True) for f, rows in table.groupby("fold", sort=False)}
    methods = [m for m in (MODEL, COMBINED, TURNED, MA) if set(std_columns(m)) <= set(table.columns)]
    steps = [s for s in SHOWN if s <= table["step"].max()]
    print("\n| method | nu0 | " + " | ".join(f"step {s}" for s in steps) + " |")
    print("|---|---:|" + "---|" * len(steps))
    for method in methods:
        for nu0 in PRIORS:
            pairs = []
            for a in folds:
                c = {m: np.mean(residuals[a][columns(m)].to_numpy() ** 2, axis=0) for m in methods}
                fitted = adapted(folds[a], residuals[a], c, nu0)
                for b in folds:
                    if a != b:
                        pairs.append(pair_coverage(fitted, adapted(folds[b], residuals[b], c, nu0), method, True))
            means = {s: np.mean([p[s] for p in pairs], axis=0) for s in steps}
            cells = " | ".join(f"{means[s][0]:.1f} / {means[s][1]:.1f}" for s in steps)
            print(f"| {label(method)} | {nu0:g} | {cells} |", flush=True)


if __name__ == "__main__":
    main()
