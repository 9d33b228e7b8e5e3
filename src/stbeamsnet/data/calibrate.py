"""Calibration: the statistics the simulator is tuned to, measured alike on real and simulated logs.

Both folders go through the ingest reader (`ingest.read_mission`), so every statistic sees the
same validated, timestamp-aligned tables, and a simulated folder that ingest would refuse fails
here too. For each statistic the report gives the range over the real missions, the range over
the simulated ones, and the simulator parameter that moves it most.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.ingest import IngestConfig, imu_window_array, read_mission
from stbeamsnet.data.rawfiles import list_missions

# name -> (what it measures, the simulate.* parameter that moves it most)
STATS = {
    "speed_mean_mps": ("mean speed (norm of the DVL vector)", "speed_levels_mps"),
    "speed_std_mps": ("std of the speed", "p_speed_change, speed_levels_mps"),
    "speed_step_p99_mps": (
        "99th percentile of the absolute speed change between epochs",
        "accel_max_mps2, turn_speed_loss_s",
    ),
    "dvl_y_std_mps": ("std of body-frame lateral velocity (DVL Y)", "sway_per_yaw_rate_m, current_mps"),
    "dvl_z_std_mps": ("std of DVL Z", "heave_per_pitch_rate_m, pitch_wave_deg"),
    "ma3_rmse_mps": ("speed RMSE of the moving average of the 3 previous DVL vectors", "p_turn, p_speed_change"),
    "last_rmse_mps": ("speed RMSE of repeating the previous DVL vector", "p_turn, p_speed_change"),
    "dvl_y_per_gyro_z_m": ("slope of DVL Y on the interval's mean GYRO Z", "sway_per_yaw_rate_m"),
    "dvl_z_per_gyro_y_m": ("slope of DVL Z on the interval's mean GYRO Y", "heave_per_pitch_rate_m"),
    "gyro_z_std_rps": ("std of GYRO Z (yaw rate)", "p_turn, yaw_rate_max_rps"),
    "gyro_x_std_rps": ("std of GYRO X (roll rate)", "roll_per_yaw_rate_s, roll_wave_deg"),
    "gyro_y_std_rps": ("std of GYRO Y (pitch rate)", "pitch_wave_deg, pitch_max_deg"),
    "turn_rate_p99_rps": ("99th percentile of the absolute interval mean of GYRO Z", "yaw_rate_max_rps"),
    "acc_x_std_mps2": ("std of ACC X", "pitch_max_deg, accel_max_mps2"),
    "acc_y_std_mps2": ("std of ACC Y", "roll_per_yaw_rate_s"),
    "acc_z_std_mps2": ("std of ACC Z", "heave_per_pitch_rate_m, pitch_wave_deg"),
    "acc_y_mean_mps2": ("mean ACC Y (roll trim)", "roll_trim_deg"),
    "acc_noise_mps2": ("median in-interval std of ACC first differences / sqrt 2", "acc_noise_mps2"),
    "gyro_noise_rps": ("median in-interval std of GYRO first differences / sqrt 2", "gyro_noise_rps"),
    "dvl_noise_mps": ("robust std of DVL second differences / sqrt 6", "dvl_noise_mps"),
    "depth_span_m": ("max - min depth", "p_depth_change, depth_m"),
    "heading_rate_dps": ("mean absolute heading change per second (GT yaw)", "p_turn, arc_rate_rps"),
}


@dataclass(frozen=True)
class CalibrateConfig:
    real_dir: str = "../shared/data/snapir-akit"  # the reference logs
    sim_dir: str | None = None  # a simulated folder to compare; None: simulate the current `simulate` config
    out_json: str = "reports/calibration.json"
    out_md: str = "reports/calibration.md"


def _rmse(error: np.ndarray) -> float:
    """Return the root mean square of an array."""
    return float(np.sqrt(np.mean(np.square(error))))


def _slope(x: np.ndarray, y: np.ndarray) -> float:
    """Return the least-squares slope of y on x (with an intercept)."""
    (slope, _), *_ = np.linalg.lstsq(np.column_stack([x, np.ones_like(x)]), y, rcond=None)
    return float(slope)


def mission_stats(table: pd.DataFrame, window: int) -> dict[str, float]:
    """Return the STATS of one canonical mission table (one row per DVL epoch, IMU windows inside)."""
    dvl = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy()  # (N, 3)
    imu = imu_window_array(table, window)  # (N, W, 6) acc xyz, gyro xyz
    mean = imu.mean(axis=1)  # (N, 6) over (t_{k-1}, t_k]
    speed = np.linalg.norm(dvl, axis=1)
    n = 3
    past = np.stack([dvl[j : len(dvl) - n + j] for j in range(n)])  # (n, N - n, 3)
    target = speed[n:]
    hf = np.diff(imu, axis=1).std(axis=1) / np.sqrt(2)  # (N, 6) white-noise estimate per interval
    d2 = np.diff(dvl, n=2, axis=0)
    mad = np.median(np.abs(d2 - np.median(d2, axis=0)), axis=0)
    t = table["t_s"].to_numpy()
    yaw = np.unwrap(table["gt_yaw"].to_numpy())
    flat = imu.reshape(-1, 6)
    return {
        "speed_mean_mps": float(speed.mean()),
        "speed_std_mps": float(speed.std()),
        "speed_step_p99_mps": float(np.percentile(np.abs(np.diff(speed)), 99)),
        "dvl_y_std_mps": float(dvl[:, 1].std()),
        "dvl_z_std_mps": float(dvl[:, 2].std()),
        "ma3_rmse_mps": _rmse(np.linalg.norm(past.mean(axis=0), axis=1) - target),
        "last_rmse_mps": _rmse(np.linalg.norm(past[-1], axis=1) - target),
        "dvl_y_per_gyro_z_m": _slope(mean[:, 5], dvl[:, 1]),
        "dvl_z_per_gyro_y_m": _slope(mean[:, 4], dvl[:, 2]),
        "gyro_z_std_rps": float(flat[:, 5].std()),
        "gyro_x_std_rps": float(flat[:, 3].std()),
        "gyro_y_std_rps": float(flat[:, 4].std()),
        "turn_rate_p99_rps": float(np.percentile(np.abs(mean[:, 5]), 99)),
        "acc_x_std_mps2": float(flat[:, 0].std()),
        "acc_y_std_mps2": float(flat[:, 1].std()),
        "acc_z_std_mps2": float(flat[:, 2].std()),
        "acc_y_mean_mps2": float(flat[:, 1].mean()),
        "acc_noise_mps2": float(np.median(hf[:, :3], axis=0).mean()),
        "gyro_noise_rps": float(np.median(hf[:, 3:], axis=0).mean()),
        "dvl_noise_mps": float((1.4826 * mad / np.sqrt(6)).mean()),
        "depth_span_m": float(np.ptp(table["gt_alt"].to_numpy())),
        "heading_rate_dps": float(np.degrees(np.abs(np.diff(yaw)).sum() / (t[-1] - t[0]))),
    }


def folder_stats(raw_dir: Path, ingest: IngestConfig) -> pd.DataFrame:
    """Return one row of STATS per mission of a raw folder (index: mission name)."""
    rows = {name: mission_stats(read_mission(folder, ingest), ingest.window) for name, folder in list_missions(raw_dir)}
    return pd.DataFrame.from_dict(rows, orient="index")[list(STATS)]


def compare(real: pd.DataFrame, sim: pd.DataFrame) -> pd.DataFrame:
    """Return per statistic the real and simulated min, median, max, and whether the sim median is in the real range."""
    out = pd.DataFrame(
        {
            "real_min": real.min(),
            "real_median": real.median(),
            "real_max": real.max(),
            "sim_min": sim.min(),
            "sim_median": sim.median(),
            "sim_max": sim.max(),
        }
    )
    out["inside"] = (out["sim_median"] >= out["real_min"]) & (out["sim_median"] <= out["real_max"])
    out["parameter"] = [STATS[name][1] for name in out.index]
    return out


def to_markdown(table: pd.DataFrame, real_dir: str, sim_dir: str) -> str:
    """Return the comparison as a Markdown report."""
    lines = [
        "# Simulator calibration",
        "",
        f"Real: `{real_dir}`. Simulated: `{sim_dir}`. Range = min .. median .. max over missions.",
        f"{int(table['inside'].sum())} of {len(table)} simulated medians lie inside the real range.",
        "",
        "| statistic | real | simulated | inside | parameter |",
        "|---|---|---|---|---|",
    ]
    for name, row in table.iterrows():
        real = f"{row.real_min:.4g} .. {row.real_median:.4g} .. {row.real_max:.4g}"
        sim = f"{row.sim_min:.4g} .. {row.sim_median:.4g} .. {row.sim_max:.4g}"
        lines.append(
            f"| `{name}`: {STATS[name][0]} | {real} | {sim} | {'yes' if row.inside else '**no**'} | `{row.parameter}` |"
        )
    return "\n".join(lines) + "\n"


def report(real: pd.DataFrame, sim: pd.DataFrame, real_dir: str, sim_dir: str) -> tuple[dict, str]:
    """Return the calibration as a JSON-ready dict (summary and per-mission values) and as Markdown."""
    table = compare(real, sim)
    stats = {
        name: {
            **{k: float(row[k]) for k in ("real_min", "real_median", "real_max", "sim_min", "sim_median", "sim_max")},
            "inside": bool(row["inside"]),
            "parameter": row["parameter"],
        }
        for name, row in table.iterrows()
    }
    data = {
        "real_dir": real_dir,
        "sim_dir": sim_dir,
        "inside": int(table["inside"].sum()),
        "n_stats": len(table),
        "stats": stats,
        "missions": {"real": real.to_dict(orient="index"), "sim": sim.to_dict(orient="index")},
    }
    return data, to_markdown(table, real_dir, sim_dir)
