"""Print, per mission, what the DVL step-bias test flags: on the logs as they are, with a step, with a drift.

    python benchmarks/bias_flags.py [raw_dir]       # default: ../shared/data/snapir-akit (the real logs)

The settings are the ingest.bias_* values (BIAS below, as conf/config.yaml sets them). The first table runs the
test on each mission as it is, where every flag is a false alarm on logs known to be sound, and with a 30 s
outage masked from epoch 100 (the prediction carried through it). The others add to DVL X, from epoch 150 to the
end, a step of each size or a drift of each rate per epoch, and count the biased epochs flagged ("+n before": n
flags before epoch 150). Each run chooses the IMU axes and the DVL lag from its own vectors, as ingest does.
"""

import argparse
import sys
from pathlib import Path

import numpy as np
from scipy.special import chdtri

from stbeamsnet.data.ingest import IngestConfig
from stbeamsnet.data.innovation import bias_test
from stbeamsnet.data.levelling import label
from stbeamsnet.data.rawfiles import DVL_COLUMNS, IMU_COLUMNS, list_missions, mission_files, read_csv

ROOT = Path(__file__).resolve().parents[1]
BIAS = IngestConfig()  # the ingest.bias_* keys, as conf/config.yaml sets them (a test keeps the two equal)
ONSET, OUTAGE = 150, (100, 130)  # the first biased epoch; the masked outage's epochs [first, last + 1)
STEPS_MPS = (0.1, 0.2, 0.3, 0.5, 1.0)
DRIFTS_MPS = (0.01, 0.02, 0.05, 0.1)  # per epoch


def biased(v: np.ndarray, step: float = 0.0, drift: float = 0.0) -> np.ndarray:
    """Return v with `step` plus `drift` per epoch added to x from ONSET on."""
    out = v.copy()
    out[ONSET:, 0] += step + drift * np.arange(1, len(v) - ONSET + 1)
    return out


def mission_rows(folder: Path) -> dict:
    """Return the cells of one mission folder's rows in every table."""
    paths = mission_files(folder)
    imu = read_csv(paths["IMU"], IMU_COLUMNS)
    dvl = read_csv(paths["DVL"], DVL_COLUMNS)
    t_imu, t_dvl, v = imu[:, 0], dvl[:, 0], dvl[:, 1:4]
    ok = np.ones(len(v), dtype=bool)

    def test(v_dvl, valid=ok):
        return bias_test(t_imu, imu[:, 1:7], t_dvl, v_dvl, valid, BIAS)

    flags, stat, signs, lag = test(v)
    gap = ok.copy()
    gap[slice(*OUTAGE)] = False
    n = len(v) - ONSET

    def found(f):
        before = int(f[:ONSET].sum())
        return f"{int(f[ONSET:].sum())}/{n}" + (f" +{before} before" if before else "")

    return {
        "clean": [
            label(signs),
            f"{lag:.1f}",
            str(int(flags.sum())),
            f"{np.nanmax(stat):.1f}",
            str(int(test(v, gap)[0].sum())),
        ],
        "step": [found(test(biased(v, step=s))[0]) for s in STEPS_MPS],
        "drift": [found(test(biased(v, drift=r))[0]) for r in DRIFTS_MPS],
    }


def table(title: str, header: list[str], rows: dict[str, list[str]]) -> None:
    print(f"\n{title}\n")
    print("| mission | " + " | ".join(header) + " |")
    print("|---|" + "---:|" * len(header))
    for name, cells in rows.items():
        print(f"| {name} | " + " | ".join(cells) + " |")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("raw_dir", nargs="?", default=ROOT.parent / "shared/data/snapir-akit", type=Path)
    raw_dir = parser.parse_args().raw_dir
    if not raw_dir.is_dir():
        print(f"{raw_dir}: no such folder of missions", file=sys.stderr)
        return 1
    rows = {name: mission_rows(folder) for name, folder in list_missions(raw_dir)}
    limit = chdtri(3, BIAS.bias_alpha)
    print(f"DVL step-bias test on {raw_dir} (chi-square limit {limit:.1f} at alpha {BIAS.bias_alpha:g}):")
    clean = ["IMU axes", "DVL lag [s]", "flagged", "largest statistic", f"flagged, outage {OUTAGE[0]}..{OUTAGE[1] - 1}"]
    table("The logs as they are:", clean, {k: r["clean"] for k, r in rows.items()})
    steps = [f"step {s} m/s" for s in STEPS_MPS]
    table(f"Biased epochs flagged, a step on x from epoch {ONSET}:", steps, {k: r["step"] for k, r in rows.items()})
    drifts = [f"drift {r} m/s/epoch" for r in DRIFTS_MPS]
    table(f"Biased epochs flagged, a drift on x from epoch {ONSET}:", drifts, {k: r["drift"] for k, r in rows.items()})
    return 0


if __name__ == "__main__":
    sys.exit(main())
