"""Print, per mission, how many epochs each validity check flags, and how close the logs come to each threshold.

    python benchmarks/validity_flags.py [raw_dir]       # default: ../shared/data/snapir-akit (the real logs)

The thresholds are the `ingest.*` defaults of conf/ (IngestConfig). A check that flags nothing on logs
known to be sound is free of false alarms there; the second table shows the margin to each threshold.
"""

import argparse
import sys
from pathlib import Path

import numpy as np

from stbeamsnet.data.ingest import IngestConfig
from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS, list_missions, mission_files, read_csv
from stbeamsnet.data.validity import (
    DVL_FAULTS,
    IMU_CHECKS,
    acc_norm_by_interval,
    constant_runs,
    dvl_motion_faults,
    dvl_value_faults,
    fault_counts,
    gyro_gt_ratios,
    imu_findings,
    runs,
)

ROOT = Path(__file__).resolve().parents[1]


def mission_flags(folder: Path, cfg: IngestConfig) -> tuple[dict, dict]:
    """Return ({check: DVL epochs flagged}, {statistic: value}) of one mission folder."""
    paths = mission_files(folder)
    imu = read_csv(paths["IMU"], IMU_COLUMNS)
    dvl = read_csv(paths["DVL"], DVL_COLUMNS, may_be_missing=tuple(DVL_COLUMNS[1:]))
    gt = read_csv(paths["GT"], GT_COLUMNS)
    t_dvl, v = dvl[:, 0], dvl[:, 1:4]
    gt_speed = np.interp(t_dvl, gt[:, 0], np.linalg.norm(gt[:, 4:7], axis=1))
    fault = dvl_motion_faults(
        t_dvl, v, dvl_value_faults(v, cfg.dvl_sentinels_mps, cfg.dvl_sentinel_tol_mps), gt_speed, cfg
    )
    flags = fault_counts(fault[1:])  # epochs k >= 1, as the ingested table counts them
    findings = imu_findings(paths["IMU"], imu, t_dvl, gt, cfg)
    flags |= {check: sum(f.epochs for f in findings if f.check == check) for check in IMU_CHECKS}

    dt = float(np.median(np.diff(imu[:, 0])))
    longest = max((imu[b, 0] - imu[a, 0] for c in range(1, 7) for a, b in constant_runs(imu[:, c])), default=0.0)
    at_extreme = max(int((imu[:, c] == imu[:, c].max()).sum()) for c in range(1, 7))
    at_extreme = max(at_extreme, *(int((imu[:, c] == imu[:, c].min()).sum()) for c in range(1, 7)))
    norm = acc_norm_by_interval(imu, np.searchsorted(imu[:, 0], t_dvl, side="right"))
    ratios = [g / r for _, _, _, g, r in gyro_gt_ratios(imu, t_dvl, gt, cfg.gyro_gt_window_s, cfg.min_gt_rate_radps)]
    ok = fault == ""
    stats = {
        "min DVL speed [m/s]": float(np.linalg.norm(v[ok], axis=1).min()),
        "max jump [m/s]": float(np.linalg.norm(np.diff(v, axis=0), axis=1)[ok[1:] & ok[:-1]].max()),
        "longest DVL repeat [s]": float(longest_repeat(t_dvl, v, ok)),
        "longest constant [s]": float(longest),
        "most at extreme [s]": at_extreme * dt,
        "mean ACC norm per interval [m/s^2]": f"{norm.min():.2f} .. {norm.max():.2f}",
        "gyro/GT ratio": f"{min(ratios):.2f} .. {max(ratios):.2f}" if ratios else "-",
    }
    return flags, stats


def longest_repeat(t: np.ndarray, v: np.ndarray, ok: np.ndarray) -> float:
    """Return the longest time one valid DVL vector was repeated exactly [s] (0 when none ever is)."""
    same = ok[1:] & ok[:-1] & (v[1:] == v[:-1]).all(axis=1)
    return max((t[last + 1] - t[first] for first, last in runs(same)), default=0.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("raw_dir", nargs="?", default=str(ROOT.parent / "shared" / "data" / "snapir-akit"))
    args = parser.parse_args()
    cfg = IngestConfig()
    rows = [(name, *mission_flags(folder, cfg)) for name, folder in list_missions(Path(args.raw_dir))]
    checks = [*DVL_FAULTS, *IMU_CHECKS]
    print(f"Epochs flagged per check ({args.raw_dir}; DVL checks mask epochs, IMU checks refuse the mission):\n")
    print("| mission | " + " | ".join(checks) + " | total |")
    print("|---|" + "---:|" * (len(checks) + 1))
    for name, flags, _ in rows:
        print(f"| {name} | " + " | ".join(str(flags[c]) for c in checks) + f" | {sum(flags.values())} |")
    thresholds = {
        "min DVL speed [m/s]": f"zero below {cfg.dvl_zero_mps}",
        "max jump [m/s]": f"jump above {cfg.dvl_max_jump_mps}",
        "longest DVL repeat [s]": f"stale from {cfg.max_stale_s}",
        "longest constant [s]": f"frozen above {cfg.max_frozen_s}",
        "most at extreme [s]": f"saturated above {cfg.max_saturated_s}",
        "mean ACC norm per interval [m/s^2]": f"inside {list(cfg.acc_norm_interval_range_mps2)}",
        "gyro/GT ratio": f"inside {list(cfg.gyro_gt_ratio_range)}",
    }
    print("\nHow close each mission comes to the thresholds:\n")
    print("| mission | " + " | ".join(thresholds) + " |")
    print("|---|" + "---:|" * len(thresholds))
    for name, _, stats in rows:
        cells = [f"{stats[k]:.3g}" if isinstance(stats[k], float) else stats[k] for k in thresholds]
        print(f"| {name} | " + " | ".join(cells) + " |")
    print("| threshold | " + " | ".join(thresholds.values()) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
