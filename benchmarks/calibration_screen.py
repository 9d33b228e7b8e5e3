"""Print how a forecast's calibrated intervals cover on a mission they were not fitted on, validation missions only.

    python benchmarks/calibration_screen.py [project]    # default: this repository, after `dvc repro`

For every fold, the first seed's configured model and the baselines forecast the fold's validation missions
through their long outages (horizon.max_s) under the train stage's noise draws (evaluate.noise_draws), each with
its standard deviation before calibration. Each fold's table is then calibrated as the train stage calibrates a
test mission's (evaluation/coverage.py: a variance scale per step and axis) and scored on every other fold's
table: fitted on one mission, scored on another, which is what a test mission is to its fold. Two forecast
distributions are compared: the Gaussian of the scaled sigma, and sigma times a Student-t of the scale's
effective degrees of freedom (coverage.variance_dof). Printed: the coverage [%] of the central 68.27 % and 95.45 %
intervals, pooled over the axes and over every (fitted, scored) pair of folds, at a few steps. No test mission is
read.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd
from partner_screen import validation_tables

from stbeamsnet.config import load_params
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.evaluation.coverage import LEVELS, calibrate, dof, errors, uncertain, variance_dof, variance_scales
from stbeamsnet.evaluation.coverage import coverage as covered
from stbeamsnet.names import label

SHOWN = (1, 10, 30, 60)  # steps printed (those within the outages)


def pair_coverage(fitted: pd.DataFrame, scored: pd.DataFrame, method: str, t: bool) -> dict[int, list[float]]:
    """Return per shown step the coverage [%] of each level on `scored` of `method` calibrated on `fitted`, on the
    missions of `scored` that `fitted` does not hold (with split.n_val of 2 or more, folds share missions)."""
    scored = scored[~scored["mission"].isin(set(fitted["mission"]))]
    table = calibrate(scored, variance_scales(fitted), variance_dof(fitted) if t else None)
    e, sigma = errors(table, method)
    nu, step = dof(table, method), table["step"].to_numpy()
    return {
        s: [100 * float(covered(e[step == s], sigma[step == s], lv, nu[step == s]).mean()) for lv in LEVELS]
        for s in SHOWN
        if (step == s).any()
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    args = parser.parse_args()
    params = load_params(args.project / "params.yaml")
    noise = NoiseConfig(**params["dataset"]["noise"])
    draws = params["evaluate"]["noise_draws"]
    table = validation_tables(args.project, params, params["train"]["seeds"][0], noise, draws)
    folds = {f: rows.reset_index(drop=True) for f, rows in table.groupby("fold", sort=False)}
    steps = [s for s in SHOWN if s <= table["step"].max()]
    print(f"\nEach fold's validation table calibrated, then scored on the other {len(folds) - 1} folds' tables.")
    print("Coverage [%] of the 68.27 % / 95.45 % intervals, pooled over the axes and the pairs of folds.\n")
    print("| method | distribution | " + " | ".join(f"step {s}" for s in steps) + " |")
    print("|---|---|" + "---|" * len(steps))
    for method in uncertain(table):
        for t, name in ((False, "Gaussian"), (True, "Student-t")):
            pairs = [pair_coverage(folds[a], folds[b], method, t) for a in folds for b in folds if a != b]
            means = {s: np.mean([p[s] for p in pairs], axis=0) for s in steps}
            cells = " | ".join(f"{means[s][0]:.0f} / {means[s][1]:.0f}" for s in steps)
            print(f"| {label(method)} | {name} | {cells} |")


if __name__ == "__main__":
    main()
