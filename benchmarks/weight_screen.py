"""Print how much of a combination's fitted weights to keep: fitted on one validation mission, scored on another.

    python benchmarks/weight_screen.py [project]    # default: this repository, after `dvc repro`

A fold's combinations (evaluation/combination.py) are weighted on its validation missions alone, a few long
outages of one mission, and then forecast a mission they have not seen. This screen does the same with the train
stage's validation tables (reports/horizon/<fold>/<run>.validation.csv, every seed of the configured model):
each fold's weights from step 2 on, w = 1/2 + lam (w_fit - 1/2), are fitted on its table and score every other
fold's, for each share lam kept of the fitted weight (1: the fitted weights; 0: the plain mean of the two). Step 1
is left out: its weight comes from every validation epoch, not from these outages. Printed per partner: the RMSE
of the velocity vector (what the navigation integrates) and of the speed over the (fitted, scored) pairs, at a
few steps and as the mean over the steps. No test mission is read.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.config import load_params
from stbeamsnet.evaluation.combination import fitted_weights
from stbeamsnet.evaluation.coverage import table_steps
from stbeamsnet.names import MODEL, PARTNERS, columns, label, run_name, true_columns

SHARES = (0.0, 0.25, 0.5, 0.75, 1.0)  # lam: the share of the fitted weight kept
SHOWN = (2, 10, 30, 60)


def squared_errors(table: pd.DataFrame, partner: str, w: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Return the combination's squared vector and speed errors (N,) on a table, w (steps,) its weight per step."""
    step = table_steps(table)
    share = w[np.minimum(step, len(w)) - 1][:, None]
    v = share * table[columns(MODEL)].to_numpy(np.float64) + (1 - share) * table[columns(partner)].to_numpy(np.float64)
    truth = table[true_columns()].to_numpy(np.float64)
    return np.sum((v - truth) ** 2, axis=1), (np.linalg.norm(v, axis=1) - np.linalg.norm(truth, axis=1)) ** 2


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    args = parser.parse_args()
    root = args.project
    params = load_params(root / "params.yaml")
    horizon = root / params["paths"]["horizon"]
    folds = params["split"]["test_missions"]
    tables = {
        (seed, fold): pd.read_csv(horizon / fold / f"{run_name(seed)}.validation.csv")
        for seed in params["train"]["seeds"]
        for fold in folds
    }
    for name, partner in PARTNERS.items():
        if not all(set(columns(partner)) <= set(t.columns) for t in tables.values()):
            continue
        print(f"\n{label(name)}: RMSE [m/s] of the velocity vector | of the speed, over the (fitted, scored) pairs\n")
        print("| share kept | " + " | ".join(f"{s} s" for s in SHOWN) + " | mean over the steps |")
        print("|---:|" + "---|" * (len(SHOWN) + 1))
        for lam in SHARES:
            vector, speed = [], []
            for (seed, fitted), fit_table in tables.items():
                w = 0.5 + lam * (np.asarray(fitted_weights(fit_table, name)) - 0.5)
                for scored in folds:
                    if scored != fitted:
                        table = tables[(seed, scored)]
                        e_v, e_s = squared_errors(table, partner, w)
                        step = table_steps(table)
                        vector.append([e_v[step == s].mean() for s in range(1, len(w) + 1)])
                        speed.append([e_s[step == s].mean() for s in range(1, len(w) + 1)])
            v, s = np.sqrt(np.mean(vector, axis=0)), np.sqrt(np.mean(speed, axis=0))
            cells = [f"{v[k - 1]:.3f} \\| {s[k - 1]:.3f}" for k in SHOWN if k <= len(v)]
            print(f"| {lam} | " + " | ".join(cells) + f" | {v[1:].mean():.4f} \\| {s[1:].mean():.4f} |")


if __name__ == "__main__":
    main()
