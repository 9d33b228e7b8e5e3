"""Figures: forecast-vs-truth traces of a test mission."""
from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

AXES = ("vx", "vy", "vz")


def speed(table: pd.DataFrame, prefix: str) -> np.ndarray:
    """Return the speed of the vectors `<prefix>_vx..vz` (or `vx_true..` for prefix 'true')."""
    cols = [f"{a}_true" for a in AXES] if prefix == "true" else [f"{prefix}_{a}" for a in AXES]
    return np.linalg.norm(table[cols].to_numpy(), axis=1)


def forecast_figure(table: pd.DataFrame, title: str, path: Path, methods: list[str] | None = None) -> Path:
    """Write a figure of each method's forecast speed against the truth at the outage epochs."""
    from stbeamsnet.experiment import methods_of

    methods = methods or methods_of(table)
    fig, ax = plt.subplots(figsize=(9, 3.2))
    t = table["t_s"].to_numpy()
    ax.plot(t, speed(table, "true"), "k-", lw=1.5, label="truth (clean DVL)")
    for m in methods:
        ax.plot(t, speed(table, m), ".-", lw=0.8, ms=3, label=m)
    ax.set_xlabel("time [s] (outage epochs)")
    ax.set_ylabel("speed [m/s]")
    ax.set_title(f"Forecast vs truth during outages: {title}")
    ax.legend(ncol=len(methods) + 1, fontsize=8, loc="best")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return Path(path)
