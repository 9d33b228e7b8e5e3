"""The dataset stage: the complete-outage scenario and the samples every method sees.

A sample is one DVL epoch k: the IMU window of the last `imu_intervals` DVL intervals up to t_k (the
paper's is the one interval (t_{k-1}, t_k] between the last DVL epoch and the target; n intervals span the
whole DVL history), the n previous *measured* DVL vectors (unit-under-test noise), and the clean DVL
vector at k as the target. It also keeps what only the scoring may use: the clean versions
of the n past vectors (the noise-floor oracle) and the GT attitude at k (navigation-frame costs).

Which epochs are used:
- scored: the outage epochs of the test mission only (the vector removed every `period_s` seconds,
  `length_s` consecutive epochs at a time), whose n predecessors are always measured;
- trained on (`train_on`): `all` takes every epoch with n predecessors in the training missions,
  since a training mission is fully measured and the forecasting task is the same at every epoch
  (four times the samples of `outage`); `outage` takes the outage epochs only, as the paper's
  scenario does literally.

Invalid DVL epochs (ingest's `dvl_valid`: bottom lock lost, sentinels, zeros, jumps) are real outages:
never a target, never a measured past vector, never scored. A window is dropped when its target, its
n past vectors or, for a scheduled outage epoch, any epoch since the n before its outage began is invalid.
"""

from __future__ import annotations

import zlib
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.beams import NoiseConfig, unit_under_test
from stbeamsnet.data.ingest import imu_window_array
from stbeamsnet.data.levelling import LevellingConfig, aged_vectors, check_levelling, choose_axes, levelled
from stbeamsnet.data.samples import concat, save
from stbeamsnet.data.validity import epoch_validity, fault_counts, usable_rows
from stbeamsnet.errors import ConfigError, InputError
from stbeamsnet.io import atomic_dir, write_json

PHASE_EPOCHS = 1_000_000  # phase p of a faster DVL numbers its epochs from p * PHASE_EPOCHS + 1: one key per sample


@dataclass(frozen=True)
class OutageConfig:
    period_s: int = 4  # one outage starts every period_s DVL epochs (1 Hz)
    length_s: int = 1  # consecutive missing epochs per outage (the paper: 1)


@dataclass(frozen=True)
class DatasetConfig:
    n_past: int = 3  # n previous measured DVL vectors
    imu_intervals: int = 4  # DVL intervals of IMU each sample holds, oldest first (a model may use the last few)
    train_on: str = "all"  # all | outage
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    levelling: LevellingConfig = field(default_factory=LevellingConfig)


def check_scenario(dataset: DatasetConfig, outage: OutageConfig) -> None:
    """Raise ConfigError when the outage scenario cannot give every outage n measured predecessors."""
    if dataset.n_past < 1:
        raise ConfigError(f"dataset.n_past must be >= 1, got {dataset.n_past}")
    if not 1 <= dataset.imu_intervals <= dataset.n_past + 1:
        raise ConfigError(
            f"dataset.imu_intervals must be between 1 and dataset.n_past + 1 = {dataset.n_past + 1}, "
            f"got {dataset.imu_intervals}"
        )
    if dataset.train_on not in ("all", "outage"):
        raise ConfigError(f"dataset.train_on must be 'all' or 'outage', got {dataset.train_on!r}")
    if dataset.noise.std_mps < 0:
        raise ConfigError(f"dataset.noise.std_mps must be >= 0, got {dataset.noise.std_mps}")
    if not 0 < dataset.noise.theta_deg < 90:
        raise ConfigError(f"dataset.noise.theta_deg must be between 0 and 90, got {dataset.noise.theta_deg}")
    if outage.length_s < 1:
        raise ConfigError(f"outage.length_s must be >= 1, got {outage.length_s}")
    check_levelling(dataset.levelling)
    if outage.period_s - outage.length_s < dataset.n_past:
        raise ConfigError(
            f"outage.period_s={outage.period_s} is too short: with outage.length_s={outage.length_s} "
            f"it leaves fewer than dataset.n_past={dataset.n_past} measured epochs between outages"
        )


def outage_mask(epoch: np.ndarray, outage: OutageConfig) -> np.ndarray:
    """Return True for epochs inside an outage: k mod period < length, from the first full period on."""
    epoch = np.asarray(epoch)
    return (epoch >= outage.period_s) & (epoch % outage.period_s < outage.length_s)


def mission_seed(seed: int, mission: str) -> np.random.Generator:
    """Return the noise generator of one mission, independent of which other missions exist."""
    return np.random.default_rng([seed, zlib.crc32(mission.encode())])


def draw_rng(seed: int, mission: str, draw: int) -> np.random.Generator:
    """Return the generator of test noise draw `draw` >= 1 of one mission (draw 0 is the dataset's own)."""
    return np.random.default_rng([seed, zlib.crc32(mission.encode()), draw])


def measured(table: pd.DataFrame, dataset: DatasetConfig, rng: np.random.Generator) -> np.ndarray:
    """Return the mission's measured DVL vectors (T, 3): the clean ones through the unit under test."""
    v_clean = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy()
    return unit_under_test(np.nan_to_num(v_clean), dataset.noise, rng)  # same draws whatever is invalid


def interval_s(table: pd.DataFrame) -> np.ndarray:
    """Return each row's DVL interval t_k - t_{k-1} [s] (T,); the first row gets the median one."""
    t_s = table["t_s"].to_numpy(np.float64)
    return np.diff(t_s, prepend=t_s[0] - (np.median(np.diff(t_s)) if len(t_s) > 1 else 1.0))


def build_windows(
    table: pd.DataFrame,
    mission: str,
    dataset: DatasetConfig,
    outage: OutageConfig,
    rng: np.random.Generator,
    window: int,
    valid: np.ndarray | None = None,
    axes: tuple[float, ...] = (1.0, 1.0, 1.0),
) -> dict[str, np.ndarray]:
    """Return the samples (arrays named as ARRAYS) of one ingested mission table; `valid` (per row, default
    all) marks the valid DVL epochs, and windows that need an invalid one are dropped. `axes`: the signs of
    the IMU axes against the DVL's for the levelled acceleration (levelling.py)."""
    n = dataset.n_past
    v_clean = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy()
    v_measured = measured(table, dataset, rng)
    epoch = table["epoch"].to_numpy().astype(np.int64)
    t_s = table["t_s"].to_numpy()
    rows = np.arange(n, len(table))
    if valid is not None:
        step = np.where(outage_mask(epoch, outage), epoch % outage.period_s, 0)  # epochs since the outage began
        rows = rows[usable_rows(np.asarray(valid, dtype=bool), n + step)[rows]]
    past = rows[:, None] - np.arange(n, 0, -1)[None, :]  # (N, n) oldest first
    windows = imu_window_array(table, window)  # (T, window, 6): row k holds the interval (t_{k-1}, t_k]
    ok = np.ones(len(table), bool) if valid is None else np.asarray(valid, dtype=bool)
    lev = dataset.levelling
    a = levelled(windows, aged_vectors(v_measured, ok, lev.dvl_age_s), interval_s(table), axes, lev.tau_s)
    windows = np.concatenate([windows, a], axis=2)  # (T, window, 9): acc, gyro, levelled acceleration
    history = [windows[rows - j] for j in range(dataset.imu_intervals - 1, -1, -1)]
    return {
        "imu": np.concatenate(history, axis=1).astype(np.float32),  # (N, imu_intervals * window, 9)
        "dvl_past": v_measured[past].astype(np.float32),  # (N, n, 3)
        "dvl_past_clean": v_clean[past].astype(np.float32),  # (N, n, 3) oracle only
        "target": v_clean[rows].astype(np.float32),  # (N, 3)
        "attitude": table[["gt_roll", "gt_pitch", "gt_yaw"]].to_numpy()[rows],  # (N, 3) [rad], scoring only
        "mission": np.full(len(rows), mission),
        "epoch": epoch[rows],
        "t_s": t_s[rows],
        "dt_s": t_s[rows] - t_s[rows - 1],
        "is_outage": outage_mask(epoch[rows], outage),
    }


def phases(table: pd.DataFrame, period_s: float) -> list[pd.DataFrame]:
    """Return a mission's table as the m model-rate sequences of a DVL at m times the model's rate (1 / period_s):
    phase p holds every m-th epoch from its p-th row, epochs renumbered 1, 2, ... (the table itself when m = 1).

    Ingest gives every epoch k of such a DVL the IMU of the model's interval (t_{k-m}, t_k], so each phase is a
    mission at the model's rate: its past vectors are one model interval apart, and all m phases together
    forecast every epoch at the DVL's own rate. Their samples stay one mission's, phase after phase."""
    t_s = table["t_s"].to_numpy(np.float64)
    m = max(1, round(period_s / float(np.median(np.diff(t_s))))) if len(t_s) > 1 else 1
    if m == 1:
        return [table]
    out = []
    for p in range(m):
        part = table.iloc[p::m].reset_index(drop=True)
        out.append(part.assign(epoch=np.arange(1, len(part) + 1, dtype=np.int64)))
    return out


def make_dataset(
    ingested_dir: Path,
    out_dir: Path,
    dataset: DatasetConfig,
    outage: OutageConfig,
    seed: int,
    window: int,
    imu_rate_hz: float = 100.0,
) -> dict:
    """Write `samples.npz` and `summary.json` for every ingested mission; return the summary. A DVL faster than
    the model's rate, imu_rate_hz / window, is forecast at its own rate through its `phases`."""
    check_scenario(dataset, outage)
    tables = sorted(Path(ingested_dir).glob("*.parquet"), key=lambda p: mission_order(p.stem))
    if not tables:
        raise InputError(f"{ingested_dir}: no ingested missions (*.parquet); run the ingest stage")
    loaded = [(path, pd.read_parquet(path)) for path in tables]
    valids = [epoch_validity(table, path) for path, table in loaded]
    split = [phases(table, window / imu_rate_hz) for _, table in loaded]
    # The IMU axes against the DVL's, from the measured vectors: each mission's from the other missions alone
    # (a faster DVL's first phase: the others are the same mission's).
    logs = [
        (
            imu_window_array(parts[0], window),
            measured(parts[0], dataset, mission_seed(seed, path.stem)),
            ok[:: len(parts)],
            interval_s(parts[0]),
        )
        for (path, _), parts, ok in zip(loaded, split, valids)
    ]
    axes, axes_error = choose_axes(logs, dataset.levelling, [path.stem for path, _ in loaded])
    parts, missions = [], []
    for (path, table), valid, sequences in zip(loaded, valids, split):
        m = len(sequences)
        mine = []
        for p, sequence in enumerate(sequences):
            rng = mission_seed(seed, path.stem if p == 0 else f"{path.stem}/phase{p}")
            part = build_windows(sequence, path.stem, dataset, outage, rng, window, valid[p::m], axes)
            part["epoch"] = part["epoch"] + p * PHASE_EPOCHS
            mine.append(part)
        part = concat(mine)
        parts.append(part)
        scheduled = sum(int(outage_mask(q["epoch"].to_numpy()[dataset.n_past :], outage).sum()) for q in sequences)
        missions.append(
            {
                "mission": path.stem,
                "epochs": len(table),
                "duration_s": float(table["t_s"].iloc[-1] - table["t_s"].iloc[0]),
                "samples": int(len(part["target"])),
                "outage_epochs": int(part["is_outage"].sum()),
                "mean_speed_mps": float(np.linalg.norm(part["target"], axis=1).mean()),
                "invalid_epochs": int((~valid).sum()),
                "invalid_by_check": fault_counts(table["dvl_fault"]),
                "dropped_samples": int(sum(max(len(q) - dataset.n_past, 0) for q in sequences) - len(part["target"])),
                "dropped_outage_epochs": int(scheduled - part["is_outage"].sum()),
                **({"dvl_phases": m} if m > 1 else {}),  # the DVL at m times the model's rate
            }
        )
    samples = concat(parts)
    summary = {
        "missions": missions,
        "n_samples": int(len(samples["target"])),
        "n_outage": int(samples["is_outage"].sum()),
        "n_invalid": int(sum(m["invalid_epochs"] for m in missions)),
        "window": window,
        "levelling_axes": list(axes),
        "levelling_axes_error": axes_error,
        "dataset": asdict(dataset),
        "outage": asdict(outage),
        "seed": seed,
    }
    with atomic_dir(out_dir) as tmp:
        save(samples, tmp / "samples.npz")
        write_json(tmp / "summary.json", summary)
    return summary


def mission_order(name: str) -> tuple:
    """Return a sort key that puts Trajectory2 before Trajectory10."""
    digits = "".join(c for c in name if c.isdigit())
    return (name.rstrip("0123456789"), int(digits) if digits else -1, name)
