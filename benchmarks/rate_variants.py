"""Print each method's one-epoch speed RMSE on a real mission through sensor-rate variants of its logs.

The variants: the IMU at 50, 200 and 400 Hz (made from the 100 Hz log with scipy's polyphase resampler, then
resampled back by ingest), and the DVL at 2 and 5 Hz (epochs linearly interpolated between the measured ones,
the GT likewise, so that the noise model still applies to clean vectors). Each variant goes through ingest and
the dataset stage as a study would take it, and the models of one fold, which never saw the mission, forecast
its outage epochs (a DVL at m Hz: every one of its own-rate outage epochs, through its m phases). Every method
should stay within 5 % of the original log's RMSE.

    python benchmarks/rate_variants.py --models /path/to/models --fits /path/to/reports/fold_metrics

with the models and validation fits of a run on the real logs (`dvc exp run -S data.raw_dir=...`), whose fold
--fold has --mission as its test mission.
"""

from __future__ import annotations

import argparse
import shutil
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.signal import resample_poly

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, make_dataset
from stbeamsnet.data.ingest import IngestConfig, ingest
from stbeamsnet.data.samples import load
from stbeamsnet.holdout import Development, fitted_beside, forecast_all, score, trained_models
from stbeamsnet.names import COMBINED, ENSEMBLE, KF, MA, MA_TURN, MODEL, TURNED

IMU_RATES = (50, 200, 400)
DVL_RATES = (2, 5)


def imu_variant(folder: Path, dest: Path, rate_hz: int) -> None:
    """Write the mission's IMU at rate_hz (uniform, from the 100 Hz log) into dest, the other logs as they are."""
    k = folder.name.removeprefix("Trajectory")
    imu = pd.read_csv(folder / f"IMU_trajectory{k}.csv")
    t = imu.iloc[:, 0].to_numpy()
    dt = (t[-1] - t[0]) / (len(t) - 1)
    y = resample_poly(imu.iloc[:, 1:].to_numpy(), rate_hz, 100, axis=0, padtype="line")
    t_new = t[0] + np.arange(len(y)) * dt * 100 / rate_hz
    keep = t_new <= t[-1]
    out = pd.DataFrame(np.column_stack([t_new[keep], y[keep]]), columns=imu.columns)
    out.to_csv(dest / f"IMU_trajectory{k}.csv", index=False, float_format="%.17g")


def dvl_variant(folder: Path, dest: Path, m: int) -> None:
    """Write the mission's DVL and GT at m times their rate into dest: m - 1 epochs interpolated into each interval."""
    k = folder.name.removeprefix("Trajectory")
    for kind in ("DVL", "GT"):
        df = pd.read_csv(folder / f"{kind}_trajectory{k}.csv")
        t = df.iloc[:, 0].to_numpy()
        t_new = np.append((t[:-1, None] + (np.arange(m) / m)[None, :] * np.diff(t)[:, None]).ravel(), t[-1])
        cols = {c: np.interp(t_new, t, df[c].to_numpy()) for c in df.columns}
        if kind == "GT":
            cols["Yaw [rad]"] = np.mod(np.interp(t_new, t, np.unwrap(df["Yaw [rad]"].to_numpy())), 2 * np.pi)
        pd.DataFrame(cols).to_csv(dest / f"{kind}_trajectory{k}.csv", index=False, float_format="%.17g")


def variant_scores(raw: Path, work: Path, modules, fits, axes, draws: int) -> dict:
    """Return `score`'s per-method figures of the missions in raw, ingested and built as a study would."""
    ingest(raw, work / "ingested", IngestConfig())
    dataset = replace(DatasetConfig(), levelling=replace(DatasetConfig().levelling, axes=axes))
    make_dataset(work / "ingested", work / "dataset", dataset, OutageConfig(), seed=42, window=100)
    samples = load(work / "dataset" / "samples.npz")
    test, forecasts = forecast_all(samples, modules, dataset.noise, draws, 7, False, fits)
    return score(test, forecasts, 200, np.random.default_rng(0)), int(len(test["target"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--raw-dir", default="../shared/data/snapir-akit")
    parser.add_argument("--mission", default="Trajectory3")
    parser.add_argument("--fold", default=None, help="the fold whose models forecast (default: --mission)")
    parser.add_argument("--models", required=True, help="a run's models/ (<fold>/seed<s>/best.ckpt)")
    parser.add_argument("--fits", required=True, help="its reports/fold_metrics (the Kalman filter's constants)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[42, 43, 44])
    parser.add_argument("--axes", type=int, nargs=3, default=[1, -1, 1], help="the run's IMU axes' signs")
    parser.add_argument("--draws", type=int, default=5)
    args = parser.parse_args()

    from stbeamsnet.model.training import load_module

    fold = args.fold or args.mission
    dev = Development(0, Path(), Path(args.models), (fold,), tuple(args.seeds), (), None, Path(args.fits))
    models = trained_models(dev)
    modules = [(m, load_module(path)) for m, _, path in models]
    fits = fitted_beside(dev, models)
    source = Path(args.raw_dir) / args.mission
    variants = [("original", None, 0)] + [(f"IMU {r} Hz", imu_variant, r) for r in IMU_RATES]
    variants += [(f"DVL {m} Hz", dvl_variant, m) for m in DVL_RATES]
    methods = (MODEL, ENSEMBLE, COMBINED, TURNED, KF, MA, MA_TURN)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, make, rate in variants:
            work = Path(tmp) / name.replace(" ", "")
            raw = work / "raw" / args.mission
            shutil.copytree(source, raw)
            if make is not None:
                make(source, raw, rate)
            scores, n = variant_scores(raw.parent, work, modules, fits, tuple(args.axes), args.draws)
            rows[name] = ({m: scores[m]["rmse"] for m in methods}, n)
            print(f"{name}: {n} outage epochs, " + ", ".join(f"{m} {rows[name][0][m]:.5f}" for m in methods))
    base = rows["original"][0]
    print(f"\nspeed RMSE [m/s] of {args.mission}'s outage epochs (fold {fold}'s models, {args.draws} noise draws), ")
    print("and the change from the original log's:\n")
    print("| variant | outage epochs | " + " | ".join(methods) + " |")
    print("|---|---:|" + "---:|" * len(methods))
    for name, (rmse, n) in rows.items():
        cells = [f"{rmse[m]:.5f} ({100 * (rmse[m] / base[m] - 1):+.2f} %)" for m in methods]
        print(f"| {name} | {n} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
