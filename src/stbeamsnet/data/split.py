"""The split stage: leave-one-mission-out folds and the per-fold normalisation statistics.

Fold i tests on mission i. Its validation missions (early stopping) are the `n_val` missions that
follow it in the mission order, wrapping around, so they are always training missions of that fold;
normalisation is fitted on the remaining (fit) missions alone. No sample of a fold's test mission
reaches its training, validation or statistics.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from stbeamsnet.data.samples import load, select, training_mask
from stbeamsnet.errors import ConfigError
from stbeamsnet.io import atomic_dir, read_json, write_json


@dataclass(frozen=True)
class Fold:
    name: str  # the test mission's name
    test: str
    val: tuple[str, ...]
    fit: tuple[str, ...]  # training missions the model learns from and statistics come from

    def as_dict(self) -> dict:
        """Return the fold as JSON-ready lists."""
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


def make_folds(missions: list[str], test_missions: list[str], n_val: int) -> list[Fold]:
    """Return one fold per entry of `test_missions`, each a mission of `missions`."""
    missing = [m for m in test_missions if m not in missions]
    if missing:
        raise ConfigError(f"split.test_missions: {missing[0]} is not an ingested mission (have: {', '.join(missions)})")
    if not 1 <= n_val <= len(missions) - 2:
        raise ConfigError(
            f"split.n_val must be between 1 and {len(missions) - 2} for {len(missions)} missions, got {n_val}"
            + (" (-S split.n_val=1 for so few missions)" if n_val > len(missions) - 2 >= 1 else "")
        )
    folds = []
    for test in test_missions:
        i = missions.index(test)
        val = tuple(missions[(i + j) % len(missions)] for j in range(1, n_val + 1))
        fit = tuple(m for m in missions if m != test and m not in val)
        folds.append(Fold(name=test, test=test, val=val, fit=fit))
    return folds


def fit_stats(imu: np.ndarray, velocity: np.ndarray) -> dict[str, list[float]]:
    """Return per-channel mean and std of IMU windows (N, L, 6) and velocities (N, 3)."""
    imu, velocity = imu.astype(np.float64), velocity.astype(np.float64)
    return {
        "imu_mean": imu.mean(axis=(0, 1)).tolist(),
        "imu_std": np.maximum(imu.std(axis=(0, 1)), 1e-6).tolist(),
        "v_mean": velocity.mean(axis=0).tolist(),
        "v_std": np.maximum(velocity.std(axis=0), 1e-6).tolist(),
    }


def make_split(dataset_dir: Path, out_dir: Path, test_missions: list[str], n_val: int, train_on: str) -> list[Fold]:
    """Write `folds.json` and `stats/<fold>.json` (fitted on the fold's fit missions); return the folds."""
    samples = load(Path(dataset_dir) / "samples.npz")
    missions = list(dict.fromkeys(samples["mission"].tolist()))
    folds = make_folds(missions, test_missions, n_val)
    # The IMU axes' signs against the DVL's (data/levelling.py), which carrying a DVL vector forward needs for the
    # gyro (train.target=propagated): a property of the sensors' mounting, so the same for every fold.
    summary = Path(dataset_dir) / "summary.json"
    axes = read_json(summary).get("levelling_axes") if summary.exists() else None
    with atomic_dir(out_dir) as tmp:
        write_json(tmp / "folds.json", {f.name: f.as_dict() for f in folds})
        for fold in folds:
            fit = training_mask(samples, fold.fit, train_on)
            stats = fit_stats(samples["imu"][fit], samples["target"][fit])
            write_json(tmp / "stats" / f"{fold.name}.json", {**stats, **({"axes": axes} if axes else {})})
    return folds


def read_folds(split_dir: Path) -> dict[str, Fold]:
    """Return the folds written by `make_split`, by name."""
    return {
        name: Fold(name=f["name"], test=f["test"], val=tuple(f["val"]), fit=tuple(f["fit"]))
        for name, f in read_json(Path(split_dir) / "folds.json").items()
    }


def read_stats(split_dir: Path, fold: str) -> dict:
    """Return a fold's normalisation statistics."""
    return read_json(Path(split_dir) / "stats" / f"{fold}.json")


def fold_samples(samples: dict, fold: Fold, train_on: str, imu_len: int | None = None) -> tuple[dict, dict, dict]:
    """Return the (train, validation, test) samples of a fold; test holds the outage epochs only.

    With `imu_len`, every IMU window keeps its newest imu_len samples (a model that sees fewer DVL
    intervals than the dataset holds).
    """
    if imu_len is not None:
        samples = newest_imu(samples, imu_len)
    train = select(samples, training_mask(samples, fold.fit, train_on))
    val = select(samples, training_mask(samples, fold.val, train_on))
    test = select(samples, (samples["mission"] == fold.test) & samples["is_outage"])
    return train, val, test


def newest_imu(samples: dict, imu_len: int) -> dict:
    """Return the samples with each IMU window cut to its newest imu_len samples."""
    if not 1 <= imu_len <= samples["imu"].shape[1]:
        raise ConfigError(
            f"the model's IMU window of {imu_len} samples does not fit the dataset's {samples['imu'].shape[1]} "
            "(train.imu_intervals > dataset.imu_intervals?)"
        )
    return {**samples, "imu": samples["imu"][:, samples["imu"].shape[1] - imu_len :]}
