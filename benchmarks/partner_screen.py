"""Print how ST-BeamsNet's combination scores with MA and with MA-turn as its partner, on validation missions only.

    python benchmarks/partner_screen.py [project]    # default: this repository, after `dvc repro`

For every fold, the first seed's configured model forecasts the fold's validation missions through their long
outages (horizon.max_s), with MA and MA-turn (the run's own fit, from its validation.json) beside it. Each
combination's weights per step (evaluation/combination.py's, the moments of the 5 steps around each) are fitted
on the other folds' validation missions and score this fold's, so that no weight scores the rows it was fitted
on; no test mission is read. Printed: the RMSE of the velocity vector and of the speed [m/s] at a few steps
and their means over the steps.
"""

import argparse
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.config import load_params
from stbeamsnet.data.samples import load, select
from stbeamsnet.data.split import newest_imu, read_folds
from stbeamsnet.evaluation.combination import WINDOW, weight
from stbeamsnet.evaluation.folds import combined
from stbeamsnet.evaluation.forecasts import horizon_table
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.evaluation.turn import TurnModel
from stbeamsnet.io import read_json
from stbeamsnet.model.training import load_module
from stbeamsnet.names import MA, MA_TURN, MODEL, columns, label, run_name, true_columns

SHOWN = (1, 10, 20, 30, 40, 50, 60)  # steps printed (those within the outages)


def norm(v: np.ndarray) -> np.ndarray:
    return np.linalg.norm(v, axis=1)


def validation_tables(root: Path, params: dict, seed: int, noise=None, draws: int = 1) -> pd.DataFrame:
    """Return every fold's validation missions' long-outage table of the first seed's run, with a fold column: the
    vectors before each outage clean, or under `draws` draws of `noise` (the train stage's validation tables')."""
    paths = params["paths"]
    samples = load(root / paths["dataset"] / "samples.npz")
    out = []
    for name, fold in read_folds(root / paths["split"]).items():
        module = load_module(root / paths["models"] / name / run_name(seed) / "best.ckpt")
        scores = read_json(root / paths["fold_metrics"] / name / f"{run_name(seed)}.validation.json")
        if "ma_turn" not in scores:
            raise SystemExit(f"{name}: no MA-turn in its validation scores: rerun the train stage (dvc repro)")
        kf, turn = KalmanFilter.from_dict(scores["kf"]), TurnModel.from_dict(scores["ma_turn"])
        val = newest_imu(select(samples, np.isin(samples["mission"], fold.val)), module.hparams.imu_len)
        table = horizon_table(module, val, params["horizon"]["max_s"], noise, draws, params["seed"], MODEL, kf, turn)
        out.append(combined(table, scores).assign(fold=name))
        print(f"{name}: validation missions {', '.join(fold.val)}, MA-turn sway {turn.sway_m:.2f} m", flush=True)
    return pd.concat(out, ignore_index=True)


def left_out(errors: dict[str, np.ndarray], partner: str, fold: np.ndarray, step: np.ndarray) -> np.ndarray:
    """Return the network + `partner` combination's errors, each fold's weights fitted on the other folds."""
    e = np.zeros_like(errors[MODEL])
    for f in np.unique(fold):
        for s in np.unique(step):
            fit, scored = (fold != f) & (np.abs(step - s) <= WINDOW // 2), (fold == f) & (step == s)
            w = weight(errors[MODEL][fit], errors[partner][fit])
            e[scored] = w * errors[MODEL][scored] + (1 - w) * errors[partner][scored]
    return e


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    args = parser.parse_args()
    params = load_params(args.project / "params.yaml")
    table = validation_tables(args.project, params, params["train"]["seeds"][0])
    truth = table[true_columns()].to_numpy(np.float64)
    step, fold = table["step"].to_numpy(), table["fold"].to_numpy()
    errors = {m: table[columns(m)].to_numpy(np.float64) - truth for m in (MODEL, MA, MA_TURN)}
    rows = {label(m): e for m, e in errors.items()}
    rows[f"{label(MODEL)} + {label(MA)}"] = left_out(errors, MA, fold, step)
    rows[f"{label(MODEL)} + {label(MA_TURN)}"] = left_out(errors, MA_TURN, fold, step)
    steps = [s for s in SHOWN if s <= step.max()]
    speed = norm(truth)
    outages = table.groupby(["fold", "outage"]).ngroups
    print(f"\nThe validation missions' {outages} long outages; each fold's combinations weighted on the other folds.")
    metrics = (  # per row, the squared error that each RMSE averages
        (
            "velocity RMSE [m/s], the error vector's norm: what the navigation integrates",
            lambda e: np.sum(e**2, axis=1),
        ),
        ("speed RMSE [m/s], the error of the speed (the paper's metric)", lambda e: (norm(e + truth) - speed) ** 2),
    )
    for title, squared in metrics:
        print(f"\n{title}\n\n| method | " + " | ".join(f"{s} s" for s in steps) + " | mean over the steps |")
        print("|---|" + "---:|" * (len(steps) + 1))
        for name, e in rows.items():
            per = [float(np.sqrt(np.mean(squared(e)[step == s]))) for s in range(1, int(step.max()) + 1)]
            print(f"| {name} | " + " | ".join(f"{per[s - 1]:.3f}" for s in steps) + f" | {np.mean(per):.3f} |")


if __name__ == "__main__":
    main()
