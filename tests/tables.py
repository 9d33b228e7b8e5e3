"""Small canonical mission tables (the ingest stage's output layout) for tests, and the normalisation
statistics and raw inputs (64 rows, IMU window 10, 3 past DVL vectors) of the export tests' tiny model."""

import numpy as np
import pandas as pd

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows
from stbeamsnet.data.ingest import window_columns
from stbeamsnet.data.samples import concat, save
from stbeamsnet.io import write_json

STATS = {
    "imu_mean": [0.1, -0.2, -9.8, 0.0, 0.01, -0.01],
    "imu_std": [0.5, 0.4, 0.3, 0.02, 0.03, 0.05],
    "v_mean": [1.5, 0.0, 0.05],
    "v_std": [0.3, 0.1, 0.05],
    "r_mean": [0.01, -0.02, 0.0],
    "r_std": [0.05, 0.04, 0.02],
}
_RNG = np.random.default_rng(3)
IMU = (np.array(STATS["imu_mean"]) + np.array(STATS["imu_std"]) * _RNG.normal(size=(64, 10, 6))).astype(np.float32)
DVL = (np.array(STATS["v_mean"]) + np.array(STATS["v_std"]) * _RNG.normal(size=(64, 3, 3))).astype(np.float32)


def mission_table(n_epochs: int, window: int = 10, seed: int = 0, offset: float = 0.0) -> pd.DataFrame:
    """Return a canonical table of epochs 1..n_epochs with a distinct, known value in every cell."""
    rng = np.random.default_rng(seed)
    epoch = np.arange(1, n_epochs + 1)
    table = {"epoch": epoch, "t_s": epoch * 1.0025}
    for i, axis in enumerate("xyz"):
        table[f"dvl_{axis}"] = offset + 2.0 * (i == 0) + 0.1 * np.sin(epoch / 7 + i)
    for name in ("gt_lon", "gt_lat", "gt_alt", "gt_vn", "gt_ve", "gt_vd", "gt_roll", "gt_pitch", "gt_yaw"):
        table[name] = np.zeros(n_epochs)
    imu = rng.normal(size=(n_epochs, 6 * window))
    frame = pd.DataFrame(table)
    return pd.concat([frame, pd.DataFrame(imu, columns=window_columns(window))], axis=1)


def mission_samples(
    missions: list[str], n_epochs: int, window: int = 8, offset_step: float = 0.0, seeds: list[int] | None = None
) -> dict:
    """Return the samples (default dataset settings) of one mission_table per name: mission i with its
    velocities at offset offset_step * i, its table and noise from seeds[i] (default i)."""
    seeds = list(range(len(missions))) if seeds is None else seeds
    return concat(
        [
            build_windows(
                mission_table(n_epochs, window=window, seed=s, offset=offset_step * i),
                m,
                DatasetConfig(),
                OutageConfig(),
                np.random.default_rng(s),
                window=window,
            )
            for i, (m, s) in enumerate(zip(missions, seeds))
        ]
    )


def save_dataset(samples: dict, folder) -> None:
    """Write `samples` as the dataset stage does: samples.npz, and a summary.json with the IMU axes' signs that
    mission_table's IMU has against its DVL (build_windows' default, all +1)."""
    save(samples, folder / "samples.npz")
    write_json(folder / "summary.json", {"levelling_axes": [1.0, 1.0, 1.0]})
