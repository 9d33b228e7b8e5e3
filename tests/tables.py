"""Small canonical mission tables (the ingest stage's output layout) for tests."""

import numpy as np
import pandas as pd

from stbeamsnet.data.ingest import window_columns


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
