"""Print, per mission, how well IMU terms follow the DVL velocity change between two epochs.

    python benchmarks/velocity_change.py [raw_dir]      # default: ../shared/data/snapir-akit (the real logs)

The body-frame velocity obeys dv/dt = f + g_b - omega x v. Per DVL interval (by timestamp) it correlates
the measured change dv/dt with the interval's mean of
- f_x, the along-track specific force, alone;
- r v_y, yaw rate times lateral velocity: the transport term of dv_x/dt (model.rotation gives it to the network);
- f_y - g phi, the lateral specific force with the roll angle's gravity term, phi integrated from the gyro's
  x rate (known up to a constant, so every series is high-passed: less its centred 9-epoch mean);
- the whole right-hand side, a - omega x v, with a the levelled acceleration of the dataset stage
  (stbeamsnet.data.levelling: the filter's gravity taken off f, its DVL vectors dvl_age_s epochs old), in the
  IMU axes' signs that follow the change best (printed: +1 -1 +1 is the IMU's y axis mirrored).
The sign depends on the axis conventions; a correlation near zero says that term alone does not carry that
change. On the real logs r v_y follows dv_x at +0.31 to +0.68 on six of the nine missions (at most +0.12 on
the other three) and f_x at -0.25 to +0.28; in the simulator r v_y at +0.46 to +0.87.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from stbeamsnet.data.levelling import PATTERNS, LevellingConfig, gravity
from stbeamsnet.data.rawfiles import DVL_COLUMNS, IMU_COLUMNS, list_missions, mission_files, read_csv

ROOT = Path(__file__).resolve().parents[1]
G = 9.81  # [m/s^2]


def high_pass(x: np.ndarray, width: int = 9) -> np.ndarray:
    """Return x less its centred moving mean over `width` samples (edges: the mean of what is there)."""
    kernel = np.ones(width)
    return x - np.convolve(x, kernel, "same") / np.convolve(np.ones_like(x), kernel, "same")


def levelled_change(imu: np.ndarray, dvl: np.ndarray, edges: np.ndarray) -> tuple[np.ndarray, str]:
    """Return the interval means (K - 1, 2) of a - omega x v in x and y, in the sign pattern of the IMU axes (of
    PATTERNS) whose means are closest to the DVL change, and that pattern."""
    cfg = LevellingConfig()
    t_imu, t_dvl = imu[:, 0], dvl[:, 0]
    dt = np.diff(t_imu, prepend=t_imu[0] - np.median(np.diff(t_imu)))
    newest = np.clip(np.searchsorted(t_dvl, t_imu, side="right") - 1, 0, len(t_dvl) - 1)
    aged = dvl[np.clip(newest - cfg.dvl_age_s, 0, None), 1:4]
    dv = np.diff(dvl[:, 1:3], axis=0) / np.diff(t_dvl)[:, None]
    best = None
    for signs in PATTERNS:
        f, omega = imu[:, 1:4] * signs, imu[:, 4:7] * signs
        change = f + gravity(f, omega, aged, dt, cfg.tau_s) - np.cross(omega, dvl[newest, 1:4])
        means = np.array(
            [change[a:b, :2].mean(axis=0) if b > a else [np.nan] * 2 for a, b in zip(edges[:-1], edges[1:])]
        )
        error = np.nansum((means - dv) ** 2)
        if best is None or error < best[0]:
            best = (error, means, " ".join(f"{s:+.0f}" for s in signs))
    return best[1], best[2]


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
    means, axes = levelled_change(imu, dvl, edges)
    terms["dv_x ~ a_x - (omega x v)_x"] = (means[:, 0], dv[:, 0])
    out = {}
    for name, (a, b) in terms.items():
        ok = np.isfinite(a)
        out[name] = float(np.corrcoef(high_pass(a[ok]), high_pass(b[ok]))[0, 1])
    return out | {"IMU axes": axes}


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
        print(f"| {mission} | " + " | ".join(c[n] if isinstance(c[n], str) else f"{c[n]:+.2f}" for n in names) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
