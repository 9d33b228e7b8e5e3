"""Dead reckoning of the past DVL vectors to the target epoch: the reference of `train.target=propagated`, and of
`blended`, which goes the share of the way from the plain mean to the carried vectors that fits the fit samples best.

In the body frame dv/dt = a - omega x v, with a the levelled acceleration (data/levelling.py, the dataset's IMU
channels 6..8, in the DVL's axes) and omega the gyro (channels 3..5) in the DVL's axes. Each past vector, carried
over the IMU samples after its epoch and the n averaged, is a forecast by itself; the network regresses what it
misses. v in the transport term is the mean past vector, as in the rotation channels (network.rotation_terms).
The module computes it in its forward, so the checkpoint, both onboard exports, the rollouts and the recursive
horizon all carry the vectors they are given, measured or forecast.
"""

from __future__ import annotations

import numpy as np
import torch

from stbeamsnet.errors import ConfigError
from stbeamsnet.model.network import ModelConfig

CARRIED = ("propagated", "blended")  # the targets whose reference carries the past vectors


def carry_weights(imu_len: int, intervals: int, n: int, period_s: float) -> torch.Tensor:
    """Return (imu_len,) each IMU sample's weight in carrying the n past DVL vectors to t_k, in seconds.

    The vector of epoch k - m is carried over the newest m DVL intervals, so a sample of the i-th newest interval
    counts for the n - i + 1 vectors at least i epochs old, of the n averaged; the oldest interval of a window
    longer than n counts for none."""
    per = imu_len // intervals
    newest = (imu_len - 1 - torch.arange(imu_len)) // per + 1  # 1 for the samples of (t_{k-1}, t_k]
    return torch.clamp(n - newest + 1, min=0).float() * (period_s / n)


def carried(imu: torch.Tensor, dvl: torch.Tensor, axes: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    """Return the mean (B, 3) of the past vectors dvl (B, n, 3), each carried to t_k by dv/dt = a - omega x v, from
    raw IMU windows (B, L, >= 9); axes: the IMU axes' signs against the DVL's; weights: carry_weights."""
    v = dvl.mean(dim=1)
    omega = imu[:, :, 3:6] * axes
    wx, wy, wz = omega[:, :, 0], omega[:, :, 1], omega[:, :, 2]
    vx, vy, vz = v[:, 0:1], v[:, 1:2], v[:, 2:3]
    transport = torch.stack([wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx], dim=2)  # omega x v
    return v + ((imu[:, :, 6:9] - transport) * weights[:, None]).sum(dim=1)


def toward(mean, carried, share):
    """Return (B, 3) the `share` of the way from `mean` to `carried`, torch tensors or numpy arrays alike."""
    return mean + share * (carried - mean)


def blended(imu: torch.Tensor, dvl: torch.Tensor, axes: torch.Tensor, weights: torch.Tensor, share) -> torch.Tensor:
    """Return (B, 3) the `share` of the way from the mean of the past vectors to `carried`."""
    return toward(dvl.mean(dim=1), carried(imu, dvl, axes, weights), share)


def carry_stats(train: dict[str, np.ndarray], stats: dict, model: ModelConfig, intervals: int) -> dict:
    """Return what carrying the past vectors needs: the IMU axes' signs (the split's, from the dataset stage) and the
    sample period of the fit samples [s]; raise ConfigError where the configuration cannot carry them."""
    L, n = train["imu"].shape[1], train["dvl_past"].shape[1]
    if not model.levelled:
        raise ConfigError("a dead-reckoned train.target needs model.levelled: the levelled acceleration carries them")
    if intervals < n or L % intervals:
        raise ConfigError(
            f"a dead-reckoned train.target needs the IMU of whole DVL intervals, at least one per past vector: "
            f"{L} IMU samples in train.imu_intervals={intervals} for {n} vectors"
        )
    if "axes" not in stats:
        raise ConfigError(
            "a dead-reckoned train.target needs the IMU axes' signs, which the split stage writes into each fold's "
            "stats from the dataset stage's summary.json: rerun them (dvc repro split)"
        )
    return {"axes": list(stats["axes"]), "imu_period_s": float(np.median(train["dt_s"])) * intervals / L}


def carried_all(imu: np.ndarray, dvl_past: np.ndarray, stats: dict, intervals: int) -> np.ndarray:
    """Return `carried` (N, 3) of every sample, in float32 as the module computes it, in chunks as channel_stats."""
    weights = carry_weights(imu.shape[1], intervals, dvl_past.shape[1], stats["imu_period_s"])
    axes = torch.tensor(stats["axes"], dtype=torch.float32)
    out = [np.zeros((0, 3))]
    for i in range(0, len(imu), 512):
        imu_t, dvl_t = (torch.from_numpy(np.ascontiguousarray(a[i : i + 512], np.float32)) for a in (imu, dvl_past))
        out.append(carried(imu_t, dvl_t, axes, weights).double().numpy())
    return np.concatenate(out)


def residual_stats(target: np.ndarray, reference: np.ndarray) -> dict[str, list[float]]:
    """Return mean and std (3,) of target - reference on the given samples; the reference is the mean of the past
    vectors (dvl_past (N, n, 3) is averaged here) or the forecast the residual is taken from (N, 3)."""
    reference = reference.astype(np.float64)
    r = target.astype(np.float64) - (reference.mean(axis=1) if reference.ndim == 3 else reference)
    return {"r_mean": r.mean(axis=0).tolist(), "r_std": np.maximum(r.std(axis=0), 1e-6).tolist()}


def carry_share(target: np.ndarray, mean: np.ndarray, carried: np.ndarray) -> float:
    """Return the lambda that minimises |target - mean - lambda (carried - mean)|^2 over the given samples (N, 3).

    Carrying adds the levelling filter's gravity error to every vector along with the motion, so the whole way
    need not be the best one; the fit samples alone choose it, as they choose the normalisation."""
    step, wanted = carried - mean, target - mean
    return float((step * wanted).sum() / max(float((step * step).sum()), 1e-12))


def reference_stats(train: dict[str, np.ndarray], stats: dict, model: ModelConfig, target: str, intervals: int) -> dict:
    """Return `stats` with the spread of the residual from the target's reference on the fit samples `train`: the
    carried vectors for propagated (and what carrying them needs), their blend with the mean for blended (and its
    share), the mean of the past vectors otherwise."""
    # The axes serve the carried vectors alone: the other targets' checkpoints stay as they were.
    if target not in CARRIED:
        stats = {k: v for k, v in stats.items() if k != "axes"}
        return {**stats, **residual_stats(train["target"], train["dvl_past"])}
    stats = {**stats, **carry_stats(train, stats, model, intervals)}
    reference = carried_all(train["imu"], train["dvl_past"], stats, intervals)
    if target == "blended":
        mean = train["dvl_past"].astype(np.float64).mean(axis=1)
        stats["carry_share"] = carry_share(train["target"].astype(np.float64), mean, reference)
        reference = toward(mean, reference, stats["carry_share"])
    return {**stats, **residual_stats(train["target"], reference)}
