"""Print the navigation EKF's mean NEES on a validation mission before and after a covariance scale fitted on another.

    python benchmarks/nees_screen.py [project]    # default: this repository, after `dvc repro`

For every fold, each track's EKF runs through the first seed's validation missions' long outages (the train
stage's <run>.validation.csv) and gives its position covariance scale per step (navigation/outages.py,
`nees_scales`: the mean horizontal NEES over 2). A scale fitted on one fold's validation missions is then applied
to every other fold's: fitted on one mission, scored on another, which is what a test mission is to its fold.
Printed per track: the mean NEES after each navigate.outage_s, uncalibrated and so calibrated, averaged over the
(fitted, scored) pairs of folds; a consistent filter's is 2. No test mission is read.
"""

import argparse
from pathlib import Path

import numpy as np

from stbeamsnet.config import load_params
from stbeamsnet.data.samples import load
from stbeamsnet.names import MODEL, run_name, track_label
from stbeamsnet.navigation.outages import fold_offsets, nees_scales, offsets_without


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("project", nargs="?", type=Path, default=Path(__file__).resolve().parents[1])
    args = parser.parse_args()
    root = args.project
    params = load_params(root / "params.yaml")
    paths, nav = params["paths"], params["navigate"]
    samples = load(root / paths["dataset"] / "samples.npz")
    ingested = root / paths["ingested"]
    surfaces = fold_offsets(ingested, nav["max_clock_offset_s"])
    runs = [(MODEL, run_name(params["train"]["seeds"][0]))]
    scales = {}
    for fold in params["split"]["test_missions"]:
        offsets, _ = offsets_without(surfaces, fold, nav["max_clock_offset_s"])
        args_ = (root / paths["horizon"], root / paths["fold_metrics"], ingested, samples, fold, runs, offsets)
        scales[fold] = nees_scales(*args_)
        print(f"{fold}: {len(scales[fold])} tracks", flush=True)
    lengths = nav["outage_s"]
    print("\nMean NEES after each outage length (a consistent filter's: 2), uncalibrated -> calibrated on another")
    print("fold's validation missions.")
    print("\n| track | " + " | ".join(f"{L} s" for L in lengths) + " |")
    print("|---|" + "---|" * len(lengths))
    for track in next(iter(scales.values())):
        pairs = [(scales[a][track], scales[b][track]) for a in scales for b in scales if a != b]
        cells = []
        for L in lengths:
            raw = np.mean([2 * scored[L - 1] for _, scored in pairs])  # scored's mean NEES is twice its own scale
            calibrated = np.mean([2 * scored[L - 1] / fitted[L - 1] for fitted, scored in pairs])
            cells.append(f"{raw:.2f} -> {calibrated:.2f}")
        print(f"| {track_label(track)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
