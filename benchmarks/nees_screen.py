"""Print the navigation EKF's mean NEES on a validation mission calibrated as a test mission is: on another fold's.

    python benchmarks/nees_screen.py [project]    # default: this repository, after `dvc repro`
    python benchmarks/nees_screen.py [project] --adaptive false    # every EKF without its NIS scale (ekf.py)

A test mission's tracks are aided by forecasts whose sigmas its fold's validation mission calibrated (the mission's
own level, evaluation/adaptive.py, then the variance scales, coverage.py), and their position covariance is scaled
by the mean NEES of the same fold's tracks through that validation mission (navigation/outages.py, `nees_scales`).
Here each fold a plays the fold and every other fold b's validation mission the test mission: b's long-outage
table (the first seed's models, recomputed as the train stage does) is adapted with a's residual variances and
calibrated with a's scales, its tracks run, and their NEES scaled by a's. Printed per track: the mean NEES after
each navigate.outage_s, uncalibrated, calibrated by a's mean NEES over 2 alone, by that times its predictive
factor, and by that times the between-missions factor as well (the stage's; 1 with one validation mission a
fold), averaged over the (a, b) pairs; a consistent filter's is 2. With `split.n_val` of 2 or more, b's missions
that are a's validation missions too are left out of b's.
Its first version scored b's tracks with the sigmas b's own validation mission calibrated, which hid how much a
mission's forecast errors differ from another's (its aided tracks' figures were 2.0 to 3.7 on the simulator where
the test folds' are 2.7 to 7.3). No test mission is read.
"""

import argparse
from pathlib import Path

import numpy as np
from mission_scale_screen import fold_residuals
from partner_screen import validation_tables

from stbeamsnet.config import load_params
from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.samples import load
from stbeamsnet.evaluation.adaptive import adapt, residual_variance
from stbeamsnet.evaluation.coverage import calibrate, variance_scales
from stbeamsnet.evaluation.kalman import KalmanFilter
from stbeamsnet.io import read_json
from stbeamsnet.names import MODEL, run_name, track_label
from stbeamsnet.navigation.consistency import between_missions_factor, mean_scale
from stbeamsnet.navigation.outages import (
    fold_offsets,
    offsets_without,
    run_methods,
    table_nees,
)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    parser.add_argument(
        "--adaptive", choices=("true", "false"), help="navigate.adaptive for every track (default: the project's)"
    )
    args = parser.parse_args()
    root = args.project
    params = load_params(root / "params.yaml")
    paths, nav = params["paths"], params["navigate"]
    adaptive = nav.get("adaptive", False) if args.adaptive is None else args.adaptive == "true"
    nu0 = params["evaluate"].get("prior_epochs")
    noise = NoiseConfig(**params["dataset"]["noise"])
    seed = params["train"]["seeds"][0]
    samples = load(root / paths["dataset"] / "samples.npz")
    ingested = root / paths["ingested"]
    surfaces = fold_offsets(ingested, nav["max_clock_offset_s"])
    tables = {
        f: t.reset_index(drop=True)
        for f, t in validation_tables(root, params, seed, noise, params["evaluate"]["noise_draws"]).groupby("fold")
    }
    residuals = fold_residuals(root, params, seed, noise) if nu0 is not None else {f: None for f in tables}
    kfs = {
        f: KalmanFilter.from_dict(
            read_json(root / paths["fold_metrics"] / f / f"{run_name(seed)}.validation.json")["kf"]
        )
        for f in tables
    }
    offsets = {f: offsets_without(surfaces, f, nav["max_clock_offset_s"])[0] for f in tables}
    c = {f: residual_variance(residuals[f]) if nu0 is not None else {} for f in tables}
    adapted = {a: adapt(tables[a], residuals[a], c[a], nu0) for a in tables}
    scales = {a: variance_scales(adapted[a]) for a in tables}

    def nees(a: str, b: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """b's validation tracks with a's calibration, on b's missions that are not a's validation missions (all of
        them for a = b): per track its NEES (K, L), those outages pooled, and each row's outage (K,)."""
        table = calibrate(adapt(tables[b], residuals[b], c[a], nu0), scales[a])
        if a != b:
            table = table[~table["mission"].isin(set(tables[a]["mission"]))].reset_index(drop=True)
        if table.empty:
            return {}, np.array([])
        _, methods = run_methods(table, MODEL, True)
        parts, outages = table_nees(table, kfs[b], samples, ingested, methods, offsets[b], adaptive)
        return {t: np.concatenate(p) for t, p in parts.items()}, np.concatenate(outages)

    own = {a: nees(a, a) for a in tables}  # what the navigate stage scales fold a's covariance by
    fitted = {a: {t: mean_scale([v], [own[a][1]]) for t, v in own[a][0].items()} for a in tables}
    between = {a: {t: between_missions_factor(v, own[a][1]) for t, v in own[a][0].items()} for a in tables}
    plain = {a: {t: v.mean(axis=0) / 2 for t, v in own[a][0].items()} for a in tables}  # without predictive_factor
    print(f"fitted {len(fitted)} folds' position covariance scales", flush=True)
    lengths = nav["outage_s"]
    raw = {t: {L: [] for L in lengths} for t in own[next(iter(own))][0]}
    by_plain = {t: {L: [] for L in lengths} for t in raw}
    within = {t: {L: [] for L in lengths} for t in raw}
    scored = {t: {L: [] for L in lengths} for t in raw}
    for a in tables:
        for b in tables:
            if a == b:
                continue
            for t, v in nees(a, b)[0].items():
                for L in lengths:
                    raw[t][L].append(v[:, L - 1].mean())
                    by_plain[t][L].append(v[:, L - 1].mean() / plain[a][t][L - 1])
                    within[t][L].append(v[:, L - 1].mean() / (fitted[a][t][L - 1] / between[a][t][L - 1]))
                    scored[t][L].append(v[:, L - 1].mean() / fitted[a][t][L - 1])
        print(f"{a}: scored on the other folds' validation missions", flush=True)
    print("\nMean NEES after each outage length (a consistent filter's: 2): uncalibrated -> calibrated on another")
    print("fold's validation missions by their mean NEES over 2 alone -> by that times its predictive factor -> and")
    print("times the between-missions factor, as the stage does (evaluate.prior_epochs = ", end="")
    print(f"{nu0}, navigate.adaptive = {str(adaptive).lower()}, split.n_val = {params['split']['n_val']}).")
    print("\n| track | " + " | ".join(f"{L} s" for L in lengths) + " | between-missions factor (fold range) |")
    print("|---|" + "---|" * (len(lengths) + 1))
    for t in raw:
        cells = [" -> ".join(f"{np.mean(x[t][L]):.2f}" for x in (raw, by_plain, within, scored)) for L in lengths]
        factors = [float(between[a][t][0]) for a in tables]
        print(f"| {track_label(t)} | " + " | ".join(cells) + f" | {min(factors):.2f} .. {max(factors):.2f} |")


if __name__ == "__main__":
    main()
