"""Print, per mission, how well IMU terms follow the DVL velocity change between two epochs.

    python benchmarks/velocity_change.py [raw_dir]      # default: ../shared/data/snapir-akit (the real logs)

The body-frame velocity obeys dv/dt = f + g_b - omega x v. Per DVL interval (by timestamp) it correlates
the measured change dv/dt with the interval's mean of
- f_x, the along-track specific force, alone;
- r v_y, yaw rate times lateral velocity: the transport term of dv_x/dt (model.rotation gives it to the network);
- f_y - g phi, the lateral specific force with the roll angle's gravity term, phi integrated from the gyro's
  x rate (known up to a constant, so every series is high-passed: less its centred 9-epoch mean).
The sign depends on the axis conventions; a correlation near zero says that term alone does not carry that
change. On the real logs r v_y follows dv_x at +0.31 to +0.68 on six of the nine missions (at most +0.12 on
the other three) and f_x at -0.25 to +0.28; in the simulator r v_y at +0.46 to +0.87.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from stbeamsnet.data.rawfiles import DVL_COLUMNS, IMU_COLUMNS, list_missions, mission_files, read_csv

ROOT = Path(__file__).resolve().parents[1]
G = 9.81  # [m/s^2]


def high_pass(x: np.ndarray, width: int = 9) -> np.ndarray:
    """Return x less its centred moving mean over `width` samples (edges: the mean of what is there)."""
    kernel = np.ones(width)
    return x - np.convolve(x, kernel, "same") / np.convolve(np.ones_like(x), kernel, "same")


def correlations(folder: Path) -> dict[str, float]:
    """Return {term: correlation with the DVL change} of one mission folder."""
    paths = mission_files(folder)
    imu = read_csv(paths["IMU"], IMU_COLUMNS)
    dvl = read_csv(paths["DVL"], DVL_COLUMNS)
    t_imu, t_dvl = imu[:, 0], dvl[:, 0]
    phi = np.cumsum(imu[:, 4]) * float(np.median(np.diff(t_imu)))  # roll, up to a constant
    v_y = np.interp(t_imu, t_dvl, dvl[:, 2])
    edges = np.searchsorted(t_imu, t_dvl)

    def interval_mean(x):
        return np.array([x[a:b].mean() if b > a else np.nan for a, b in zip(edges[:-1], edges[1:])])

    dv = np.diff(dvl[:, 1:3], axis=0) / np.diff(t_dvl)[:, None]
    terms = {
        "dv_x ~ f_x": (interval_mean(imu[:, 1]), dv[:, 0]),
        "dv_x ~ r v_y": (interval_mean(imu[:, 6] * v_y), dv[:, 0]),
        "dv_y ~ f_y - g phi": (interval_mean(imu[:, 2] - G * phi), dv[:, 1]),
    }
    out = {}
    for name, (a, b) in terms.items():
        ok = np.isfinite(a)
        out[name] = float(np.corrcoef(high_pass(a[ok]), high_pass(b[ok]))[0, 1])
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("raw_dir", nargs="?", default=ROOT.parent / "shared/data/snapir-akit", type=Path)
    raw_dir = parser.parse_args().raw_dir
    if not raw_dir.is_dir():
        print(f"{raw_dir}: no such folder of missions", file=sys.stderr)
        return 1
    rows = {name: correlations(folder) for name, folder in list_missions(raw_dir)}
    names = list(next(iter(rows.values())))
    print("| mission | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))
    for mission, c in rows.items():
        print(f"| {mission} | " + " | ".join(f"{c[n]:+.2f}" for n in names) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
