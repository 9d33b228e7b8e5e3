"""The simulated missions' logs: Phins-like IMU, DVL and ground truth read off the simulated motion, in the
raw-log layout.

Sensor errors: Phins-like IMU biases and scale factors drawn per mission, white noise that grows with
speed squared (propeller vibration dominates the Phins' own noise), and the 1e-4 rounding of the
exported files; DVL white noise on each body axis. Clocks follow the real exports: n samples spread
evenly over [0, duration], so a DVL interval holds slightly more than 100 IMU samples.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from stbeamsnet.data.rawfiles import DVL_COLUMNS, GT_COLUMNS, IMU_COLUMNS
from stbeamsnet.data.simulate import SimConfig, Trajectory, check_config, integrate, kinematics, plan_mission
from stbeamsnet.io import atomic_dir


@dataclass(frozen=True)
class Mission:
    """One simulated mission: the three raw logs as arrays, and the trajectory behind them."""

    t_imu_s: np.ndarray  # (n_imu,)
    acc_mps2: np.ndarray  # (n_imu, 3) specific force, body frame (x fwd, y right, z down)
    gyro_rps: np.ndarray  # (n_imu, 3)
    t_dvl_s: np.ndarray  # (n_dvl,)
    dvl_mps: np.ndarray  # (n_dvl, 3) body velocity over ground
    gt: np.ndarray  # (n_dvl, 9) the GT file's columns after Time
    trajectory: Trajectory


def sample_times(duration_s: float, rate_hz: float) -> np.ndarray:
    """Return round(duration * rate) instants spread evenly over [0, duration], as the real exports."""
    return np.linspace(0.0, duration_s, int(round(duration_s * rate_hz)))


def simulate_mission(cfg: SimConfig, rng: np.random.Generator) -> Mission:
    """Return one mission: plan, integrated motion, and the IMU, DVL and GT logs with sensor errors."""
    check_config(cfg)
    traj = integrate(cfg, plan_mission(cfg, rng))
    t_imu = sample_times(cfg.duration_s, cfg.imu_rate_hz)
    t_dvl = sample_times(cfg.duration_s, cfg.dvl_rate_hz)
    imu, dvl = kinematics(traj, t_imu), kinematics(traj, t_dvl)

    vibration = (imu["v_w_b"][:, :1] / cfg.noise_speed_mps) ** 2  # (n, 1), grows with propeller speed
    sensors = []
    for true, bias, scale, noise in (
        (imu["f_b"], cfg.acc_bias_mps2, cfg.acc_scale_factor, cfg.acc_noise_mps2),
        (imu["w_ib_b"], cfg.gyro_bias_rps, cfg.gyro_scale_factor, cfg.gyro_noise_rps),
    ):
        measured = (
            (1 + rng.normal(0, scale, 3)) * true
            + rng.normal(0, bias, 3)
            + vibration * rng.normal(0, 1, true.shape) * np.asarray(noise)
        )
        sensors.append(measured if cfg.imu_decimals is None else np.round(measured, cfg.imu_decimals))
    dvl_meas = dvl["v_b"] + rng.normal(0, 1, dvl["v_b"].shape) * np.asarray(cfg.dvl_noise_mps)
    euler = dvl["euler"]
    gt = np.column_stack(
        [
            dvl["lat_lon_rad"][:, 1],
            dvl["lat_lon_rad"][:, 0],
            -dvl["ned_m"][:, 2],
            dvl["v_n"],
            euler[:, 0],
            euler[:, 1],
            np.mod(euler[:, 2], 2 * np.pi),
        ]
    )
    return Mission(
        t_imu_s=t_imu, acc_mps2=sensors[0], gyro_rps=sensors[1], t_dvl_s=t_dvl, dvl_mps=dvl_meas, gt=gt, trajectory=traj
    )


def write_mission(mission: Mission, raw_dir: Path, k: int) -> Path:
    """Return raw_dir/TrajectoryK after writing the mission's three logs there in the raw layout."""
    folder = Path(raw_dir) / f"Trajectory{k}"
    folder.mkdir(parents=True, exist_ok=True)
    for kind, columns, values in (
        ("IMU", IMU_COLUMNS, np.column_stack([mission.t_imu_s, mission.acc_mps2, mission.gyro_rps])),
        ("DVL", DVL_COLUMNS, np.column_stack([mission.t_dvl_s, mission.dvl_mps])),
        ("GT", GT_COLUMNS, np.column_stack([mission.t_dvl_s, mission.gt])),
    ):
        np.savetxt(
            folder / f"{kind}_trajectory{k}.csv",
            values,
            fmt="%.12g",
            delimiter=",",
            header=",".join(columns),
            comments="",
        )
    return folder


def mission_rng(seed: int, k: int) -> np.random.Generator:
    """Return the generator of mission k: it depends on (seed, k) only, not on how many are simulated."""
    return np.random.default_rng([seed, k])


def write_missions(cfg: SimConfig, seed: int, out_dir: Path) -> list[Path]:
    """Return the mission folders after writing Trajectory1 .. TrajectoryN to out_dir (all or nothing)."""
    check_config(cfg)
    out_dir = Path(out_dir)
    with atomic_dir(out_dir) as tmp:
        for k in range(1, cfg.n_missions + 1):
            write_mission(simulate_mission(cfg, mission_rng(seed, k)), tmp, k)
    return [out_dir / f"Trajectory{k}" for k in range(1, cfg.n_missions + 1)]
