"""The samples' arrays: what the dataset stage writes and every later stage reads (`samples.npz`).

One entry per DVL epoch k with n predecessors: the IMU window (N, L, 9: acc, gyro and the levelled
acceleration of levelling.py), the n past measured DVL vectors
(N, n, 3) and their clean versions (scoring only), the clean target (N, 3), the GT attitude (scoring
only), the mission, epoch, time, DVL interval and whether k is an outage epoch.
"""

from __future__ import annotations

import numpy as np

from stbeamsnet.errors import InputError

ARRAYS = ("imu", "dvl_past", "dvl_past_clean", "target", "attitude", "mission", "epoch", "t_s", "dt_s", "is_outage")


def concat(parts: list[dict[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Return the samples of several missions stacked in mission order."""
    return {name: np.concatenate([p[name] for p in parts]) for name in ARRAYS}


def select(samples: dict[str, np.ndarray], mask: np.ndarray) -> dict[str, np.ndarray]:
    """Return the samples where `mask` is True."""
    return {name: values[mask] for name, values in samples.items()}


def training_mask(samples: dict[str, np.ndarray], missions, train_on: str) -> np.ndarray:
    """Return True for the samples of `missions` that a model may learn from."""
    mask = np.isin(samples["mission"], list(missions))
    return mask & samples["is_outage"] if train_on == "outage" else mask


def save(samples: dict[str, np.ndarray], path) -> None:
    """Write the samples to one .npz file."""
    np.savez(path, **samples)


def load(path) -> dict[str, np.ndarray]:
    """Return the samples of an .npz file written by `save`."""
    with np.load(path, allow_pickle=False) as f:
        missing = [name for name in ARRAYS if name not in f.files]
        if missing:
            raise InputError(
                f"{path}: no {missing[0]} array, written by an older dataset stage; rerun it (dvc repro dataset)"
            )
        return {name: f[name] for name in ARRAYS}


# Reflection across the vehicle's x-z plane (y -> -y): a turn to port becomes the same turn to starboard.
# Velocity, specific force and the DVL vectors are vectors (y flips); the angular rate is a pseudovector
# (its x and z components flip, y stays), so the sway that goes with the yaw rate keeps its sign.
MIRROR_IMU = np.array([1, -1, 1, -1, 1, -1, 1, -1, 1], dtype=np.float32)  # acc, gyro, levelled acceleration
MIRROR_VECTOR = np.array([1, -1, 1], dtype=np.float32)


def mirrored(samples: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """Return the samples reflected across the vehicle's x-z plane (the Earth's rate, 7e-5 rad/s, aside)."""
    out = dict(samples)
    out["imu"] = samples["imu"] * MIRROR_IMU[: samples["imu"].shape[2]]
    for name in ("dvl_past", "dvl_past_clean", "target"):
        out[name] = samples[name] * MIRROR_VECTOR
    return out
