"""The ingest stage: validation of the raw logs' content and IMU-to-DVL alignment.

A raw folder holds missions `TrajectoryK/` with `IMU_trajectoryK.csv` (~100 Hz),
`DVL_trajectoryK.csv` (~1 Hz) and `GT_trajectoryK.csv` (~1 Hz). Each mission becomes one
canonical table, one row per DVL epoch k >= 1: the DVL vector and whether it is a valid
measurement (`dvl_valid`, `dvl_fault`), the ground truth interpolated to t_k, and the IMU resampled
by timestamp at `window` instants of the interval (t_{k-1}, t_k]. The clocks are separate exports
that drift against each other, so rows are never matched by index. Every problem raises
RawLogError with a one-line message naming file and line; the files themselves are read by
`rawfiles`, faulty measurements are found by `validity`.
"""

from __future__ import annotations

import math
import os
import secrets
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.innovation import bias_faults, check_bias
from stbeamsnet.data.layout import Layout, dvl_vectors, to_dvl_axes
from stbeamsnet.data.rawfiles import (
    GT_COLUMNS,
    IMU_COLUMNS,
    SNAPIR,
    ignored_columns,
    list_missions,
    mission_files,
    read_streams,
)
from stbeamsnet.data.resample import imu_at_rate
from stbeamsnet.data.validity import (
    check_dvl,
    dvl_motion_faults,
    dvl_value_faults,
    fault_counts,
    imu_findings,
)
from stbeamsnet.errors import ConfigError, RawLogError

WINDOW_CHANNELS = ["acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"]
GT_TABLE_COLUMNS = ["gt_lon", "gt_lat", "gt_alt", "gt_vn", "gt_ve", "gt_vd", "gt_roll", "gt_pitch", "gt_yaw"]
HEAD_COLUMNS = ["epoch", "t_s", "dvl_x", "dvl_y", "dvl_z", "dvl_valid", "dvl_fault", *GT_TABLE_COLUMNS]


@dataclass(frozen=True)
class IngestConfig:
    """Resampling and validation settings of the ingest stage."""

    window: int = 100  # IMU samples per DVL interval at imu_rate_hz: the DVL rate the model forecasts at
    imu_rate_hz: float = 100.0  # the model's IMU rate; an IMU log at another rate is resampled to it
    imu_rate_range_hz: tuple[float, float] = (40.0, 1000.0)  # IMU logs outside are refused
    max_dvl_rate_hz: float = 10.0  # a DVL at m times the model's rate (m = 1, 2, ...) up to this is forecast at its own
    max_imu_gap_s: float = 0.05  # a longer hole in the IMU clock is an error, shorter ones are interpolated
    min_epochs: int = 10  # a mission with fewer DVL epochs is refused
    window_tolerance: float = 0.2  # raw IMU samples per DVL interval may differ from window by this fraction
    time_tol_s: float = 1e-6  # round-off allowed when DVL epochs are compared with the IMU and GT spans
    acc_norm_range_mps2: tuple[float, float] = (8.8, 10.8)  # mean |ACC| is ~g at sea; ~1 means g, ~1000 mg
    gyro_max_radps: float = 5.0  # no AUV turns faster; a larger rate means deg/s
    speed_max_mps: float = 10.0  # no AUV is faster; a larger DVL or GT speed means cm/s or mm/s
    # Invalid DVL epochs (validity.py): real outages, masked or refused.
    invalid_dvl: str = "mask"  # mask: never a target, a past vector or scored; refuse: the mission is refused
    dvl_sentinels_mps: tuple[float, ...] = (-32.768, -32768.0)  # invalid-measurement values (RDI PD0: -32768 mm/s)
    dvl_sentinel_tol_mps: float = 0.0005  # a component this close to a sentinel is the sentinel
    dvl_zero_mps: float = 0.01  # |DVL| below this while the GT speed exceeds moving_speed_mps is a zero report
    moving_speed_mps: float = 0.3
    dvl_max_jump_mps: float = 1.5  # a larger change per epoch from the last valid epoch; real logs: 0.79 at most
    max_stale_s: float = 3.0  # a DVL vector repeated exactly for this long is a stale output; real logs: no repeat
    # A DVL step bias (innovation.py): a valid vector that the IMU-propagated velocity disagrees with.
    bias_alpha: float = 1e-6  # false alarms per epoch of the chi-square test (3 dof: 30.7; real logs: 21.6 at most)
    bias_r_mps: tuple[float, ...] = (0.03, 0.04, 0.03)  # the DVL vector's noise std per axis (R)
    bias_q_mps: tuple[float, ...] = (0.02, 0.03, 0.02)  # the IMU propagation's error std per DVL interval (q)
    bias_turn_mps_per_rad: tuple[float, ...] = (0.2, 0.6, 0.6)  # more of it per radian turned in the interval
    bias_accel_mps2: float = 0.02  # an acceleration error that persists through an outage: m^2 (accel dt)^2
    bias_confirm: int = 3  # vectors, the failed one included, that must follow one offset before it is a bias
    bias_tau_s: float = 30.0  # the levelling filter's time constant, as dataset.levelling.tau_s
    bias_axes: tuple[int, ...] = ()  # the IMU axes' signs against the DVL's; (): per mission, the best predicting
    bias_lag_s: float | None = None  # the DVL's lead over the IMU clock [s]; None: per mission, the best of 0 .. 1
    # Faulty IMU channels (validity.py): the mission is refused.
    max_frozen_s: float = 2.0  # a channel exactly constant for longer is frozen; real logs: 0.29 s at most
    max_saturated_s: float = 0.2  # a channel at exactly its extreme value for longer in all; real logs: 0.03 s
    acc_norm_interval_range_mps2: tuple[float, float] = (8.0, 11.6)  # mean |ACC| per DVL interval; real: 9.06 .. 10.77
    gyro_gt_ratio_range: tuple[float, float] = (0.1, 10.0)  # RMS gyro over RMS GT attitude rate per axis; deg/s: ~57
    gyro_gt_window_s: float = 60.0  # the gyro-GT ratio is checked over windows of this length
    min_gt_rate_radps: float = 0.005  # below this RMS GT rate in a window the ratio is noise and is not checked

    def __post_init__(self):
        if self.window < 1 or self.min_epochs < 2 or self.max_imu_gap_s <= 0:
            raise ConfigError(f"ingest: needs window >= 1, min_epochs >= 2 and max_imu_gap_s > 0, got {self}")
        lo, hi = self.imu_rate_range_hz
        if not 0 < lo <= self.imu_rate_hz <= hi or self.max_dvl_rate_hz < self.imu_rate_hz / self.window:
            raise ConfigError(
                f"ingest: needs 0 < imu_rate_range_hz[0] <= imu_rate_hz <= imu_rate_range_hz[1], got {self}"
            )
        if self.invalid_dvl not in ("mask", "refuse"):
            raise ConfigError(f"ingest.invalid_dvl must be 'mask' or 'refuse', got {self.invalid_dvl!r}")
        check_bias(self)


def window_columns(window: int) -> list[str]:
    """Return the canonical table's IMU-window column names, channel-major: acc_x_00 .. gyro_z_99."""
    width = max(2, len(str(window - 1)))
    return [f"{ch}_{j:0{width}d}" for ch in WINDOW_CHANNELS for j in range(window)]


def imu_window_array(table: pd.DataFrame, window: int) -> np.ndarray:
    """Return the IMU windows of a canonical table as (N, window, 6), channels as WINDOW_CHANNELS."""
    flat = table[window_columns(window)].to_numpy(np.float64)  # (N, 6 * window)
    return flat.reshape(len(table), len(WINDOW_CHANNELS), window).transpose(0, 2, 1)


def read_mission(
    folder: Path, cfg: IngestConfig, notes: list[str] | None = None, layout: Layout = SNAPIR
) -> pd.DataFrame:
    """Return the canonical table of one mission folder or bag (one row per DVL epoch k >= 1); `notes` gets a
    line per DVL epoch trimmed (`common_span`) and per IMU log resampled."""
    folder = Path(folder)
    if layout.format == "rosbag":
        from stbeamsnet.data.rosbag import read_bag  # rosbags is imported only for a bag layout

        paths = {kind: folder for kind in ("IMU", "DVL", "GT")}
        imu, dvl, gt = read_bag(folder, layout.bag)
    else:
        paths, imu, dvl, gt = read_streams(folder, layout)
    dvl = dvl_vectors(dvl, layout, cfg.dvl_sentinels_mps, cfg.dvl_sentinel_tol_mps)
    imu = to_dvl_axes(imu, layout)
    dvl = common_span(paths, dvl, imu[:, 0], gt[:, 0], cfg.time_tol_s, notes)
    if len(dvl) < cfg.min_epochs:
        raise RawLogError(paths["DVL"], f"{len(dvl)} DVL epochs, a mission needs at least min_epochs={cfg.min_epochs}")
    # Sentinels and empty cells first, so that the unit check never blames them on cm/s.
    fault = dvl_value_faults(dvl[:, 1:4], cfg.dvl_sentinels_mps, cfg.dvl_sentinel_tol_mps)
    measured = np.where((fault == "")[:, None], dvl[:, 1:4], np.nan)
    names = {"IMU": layout.columns("IMU"), "GT": layout.columns("GT")}
    _check_units(paths, imu, np.column_stack([dvl[:, 0], measured]), gt, cfg, names)
    _check_spans(paths, imu[:, 0], dvl[:, 0], gt[:, 0], cfg)
    gt_speed = np.interp(dvl[:, 0], gt[:, 0], np.linalg.norm(gt[:, 4:7], axis=1))
    fault = dvl_motion_faults(dvl[:, 0], dvl[:, 1:4], fault, gt_speed, cfg)
    # The IMU's own faults are judged at its own rate (a frozen channel is exactly constant only there), and
    # before the DVL's step bias, which the IMU is trusted to find.
    findings = imu_findings(paths["IMU"], imu, dvl[:, 0], gt, cfg, names["IMU"])
    if findings:
        raise findings[0].error()
    fault = bias_faults(imu[:, 0], imu[:, 1:7], dvl[:, 0], dvl[:, 1:4], fault, cfg)
    check_dvl(paths["DVL"], dvl, fault, gt_speed, cfg)
    imu = imu_at_rate(paths["IMU"], imu, cfg.imu_rate_hz, cfg.imu_rate_range_hz, notes)
    m = dvl_stride(paths, dvl[:, 0], cfg)
    _check_intervals(paths, imu[:, 0], dvl[:, 0], cfg, m)
    return _align(imu, dvl, gt, cfg.window, fault, m)


def common_span(
    paths: dict[str, Path], dvl: np.ndarray, t_imu: np.ndarray, t_gt: np.ndarray, tol: float, notes: list[str] | None
) -> np.ndarray:
    """Return the DVL rows without a first or last epoch that lies outside the IMU's or the GT's span by more
    than `tol` and no more than one of that stream's sample periods: streams exported a sample apart (the IMU
    stopping 10 ms before the last DVL epoch). Farther out, an epoch stays, for _check_spans to refuse."""
    keep = np.ones(len(dvl), dtype=bool)
    t_dvl = dvl[:, 0]
    for t in (t_imu, t_gt):
        period = float(np.median(np.diff(t))) if len(t) > 1 else 0.0
        before = (t_dvl < t[0] - tol) & (t_dvl >= t[0] - period - tol)
        after = (t_dvl > t[-1] + tol) & (t_dvl <= t[-1] + period + tol)
        ends = np.zeros(len(dvl), dtype=bool)
        ends[[0, -1]] = True  # the first and last epochs alone: a hole inside is another problem
        keep &= ~((before | after) & ends)
    if notes is not None:
        for row in np.flatnonzero(~keep):
            notes.append(
                f"{paths['DVL']}: line {row + 2}: DVL epoch at {dvl[row, 0]:.6g} s left out, beyond the IMU or GT "
                "span by less than one of its samples"
            )
    return dvl[keep]


def ingest(
    raw_dir: Path, out_dir: Path, cfg: IngestConfig, notes: list[str] | None = None, layout: Layout = SNAPIR
) -> dict[str, dict[str, int]]:
    """Return {mission: {DVL fault: invalid epochs}} after writing out_dir/<mission>.parquet for every mission;
    `notes` gets read_mission's.

    All missions are read and validated before anything is written; the tables go to a
    temporary sibling folder that replaces out_dir only at the end, so a failure leaves an
    old out_dir as it was and no partial output.
    """
    raw_dir, out_dir = Path(raw_dir), Path(out_dir)
    missions = list_missions(raw_dir, layout)
    raw, out = raw_dir.resolve(), out_dir.resolve()
    if out == raw or out in raw.parents:
        raise RawLogError(out_dir, f"output folder would replace the raw folder {raw_dir}")
    if out_dir.exists() and not out_dir.is_dir():
        raise RawLogError(out_dir, "output path exists and is not a folder")
    tables = [(name, read_mission(folder, cfg, notes, layout)) for name, folder in missions]

    out_dir.parent.mkdir(parents=True, exist_ok=True)
    tag = f"{os.getpid()}-{secrets.token_hex(4)}"
    tmp = out_dir.parent / f".{out_dir.name}.new-{tag}"
    tmp.mkdir()  # plain mkdir, not mkdtemp: the output gets the usual permissions
    old = None
    try:
        for name, table in tables:
            table.to_parquet(tmp / f"{name}.parquet", index=False)
        if out_dir.exists():
            old = out_dir.parent / f".{out_dir.name}.old-{tag}"
            out_dir.rename(old)
        tmp.rename(out_dir)
    except BaseException:
        if old is not None and old.exists() and not out_dir.exists():
            old.rename(out_dir)  # put the previous output back
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
    return {name: fault_counts(table["dvl_fault"]) for name, table in tables}


def ignored(raw_dir: Path, layout: Layout = SNAPIR) -> str:
    """Return one line of the columns each mission's files hold beyond the layout's ('' when none):
    'Trajectory3 DVL: Temp [C]; ...'."""
    if layout.format != "csv":
        return ""
    parts = []
    for name, folder in list_missions(Path(raw_dir), layout):
        for kind, path in mission_files(folder, layout).items():
            extra = ignored_columns(path, layout.columns(kind))
            if extra:
                parts.append(f"{name} {kind}: {', '.join(extra)}")
    return "; ".join(parts)


# ---------------------------------------------------------------- content checks


def _check_units(
    paths: dict[str, Path],
    imu: np.ndarray,
    dvl: np.ndarray,
    gt: np.ndarray,
    cfg: IngestConfig,
    names: dict[str, list[str]] | None = None,
) -> None:
    """Raise RawLogError when a log's values, in SI units by now, are in obviously wrong units: the file's or
    the layout's. `names`: the IMU's and GT's columns as the layout names them."""
    names = names or {"IMU": IMU_COLUMNS, "GT": GT_COLUMNS}
    lo, hi = cfg.acc_norm_range_mps2
    acc_norm = np.linalg.norm(imu[:, 1:4], axis=1).mean()
    if not lo <= acc_norm <= hi:
        raise RawLogError(
            paths["IMU"],
            f"mean |ACC| is {acc_norm:.4g}, expected about 9.8 m/s^2 "
            f"(between {lo} and {hi}); is the accelerometer in g or mg?",
        )
    gyro = np.abs(imu[:, 4:7])
    if (gyro > cfg.gyro_max_radps).any():
        row, col = divmod(int(np.argmax(gyro > cfg.gyro_max_radps)), 3)
        raise RawLogError(
            paths["IMU"],
            f"|{names['IMU'][4 + col]}| = {gyro[row, col]:.4g} exceeds gyro_max_radps="
            f"{cfg.gyro_max_radps}; is the gyro in deg/s?",
            row + 2,
        )
    for kind, speed in (("DVL", np.linalg.norm(dvl[:, 1:4], axis=1)), ("GT", np.linalg.norm(gt[:, 4:7], axis=1))):
        if (speed > cfg.speed_max_mps).any():
            row = int(np.argmax(speed > cfg.speed_max_mps))
            typical = float(np.nanmedian(speed))
            # A unit problem scales every row; a few wild rows in a file of AUV speeds are invalid values.
            why = (
                f"the file's median speed is {typical:.3g} m/s, so not a unit problem: an invalid-measurement "
                "value? ingest.dvl_sentinels_mps lists those masked as outages"
                if kind == "DVL" and typical <= cfg.speed_max_mps
                else "is the velocity in cm/s or mm/s?"
            )
            raise RawLogError(
                paths[kind],
                f"speed {speed[row]:.4g} exceeds speed_max_mps={cfg.speed_max_mps}, which no AUV reaches; {why}",
                row + 2,
            )
    # Angles and geodetic position in radians; degrees overflow these bounds.
    bounds = {
        1: (-math.pi, 2 * math.pi),
        2: (-math.pi / 2, math.pi / 2),
        7: (-math.pi, math.pi),
        8: (-math.pi, math.pi),
        9: (-2 * math.pi, 2 * math.pi),
    }
    for col, (lo, hi) in bounds.items():
        out = (gt[:, col] < lo - 1e-9) | (gt[:, col] > hi + 1e-9)
        if out.any():
            row = int(np.argmax(out))
            raise RawLogError(
                paths["GT"],
                f"{names['GT'][col]} = {gt[row, col]:.6g} is outside [{lo:.4g}, {hi:.4g}]; is it in degrees?",
                row + 2,
            )


def _check_spans(
    paths: dict[str, Path], t_imu: np.ndarray, t_dvl: np.ndarray, t_gt: np.ndarray, cfg: IngestConfig
) -> None:
    """Raise RawLogError when the IMU clock has a hole or the IMU and GT do not cover every DVL epoch."""
    dt = np.diff(t_imu)
    if (dt > cfg.max_imu_gap_s).any():
        i = int(np.argmax(dt > cfg.max_imu_gap_s))
        raise RawLogError(
            paths["IMU"],
            f"IMU clock gap of {dt[i]:.4g} s after t = {t_imu[i]:.6g} s exceeds max_imu_gap_s={cfg.max_imu_gap_s}",
            i + 3,
        )
    tol = cfg.time_tol_s
    if t_dvl[-1] < t_gt[0] - tol or t_dvl[0] > t_gt[-1] + tol:
        raise RawLogError(
            paths["DVL"],
            f"DVL times [{t_dvl[0]:.6g}, {t_dvl[-1]:.6g}] s and GT times "
            f"[{t_gt[0]:.6g}, {t_gt[-1]:.6g}] s ({paths['GT'].name}) do not overlap",
        )
    for other, t in (("IMU", t_imu), ("GT", t_gt)):
        outside = (t_dvl < t[0] - tol) | (t_dvl > t[-1] + tol)
        if outside.any():
            row = int(np.argmax(outside))
            raise RawLogError(
                paths["DVL"],
                f"DVL time {t_dvl[row]:.6g} s is outside the {other} span "
                f"[{t[0]:.6g}, {t[-1]:.6g}] s ({paths[other].name})",
                row + 2,
            )


def dvl_stride(paths: dict[str, Path], t_dvl: np.ndarray, cfg: IngestConfig) -> int:
    """Return m, the DVL's rate over the model's (imu_rate_hz / window): a whole number from 1 to
    max_dvl_rate_hz / the model's rate, or raise RawLogError naming the measured rate and the supported ones."""
    dvl_hz, model_hz = 1 / float(np.median(np.diff(t_dvl))), cfg.imu_rate_hz / cfg.window
    m = max(1, round(dvl_hz / model_hz))
    if abs(dvl_hz / (m * model_hz) - 1) > cfg.window_tolerance or m * model_hz > cfg.max_dvl_rate_hz * (1 + 1e-9):
        rates = ", ".join(f"{j * model_hz:g}" for j in range(1, int(cfg.max_dvl_rate_hz / model_hz + 1e-9) + 1))
        raise RawLogError(
            paths["DVL"],
            f"DVL at {dvl_hz:.4g} Hz; the model forecasts at {model_hz:.4g} Hz (ingest.imu_rate_hz / ingest.window = "
            f"{cfg.imu_rate_hz:g} / {cfg.window}) and reads DVLs at {rates} Hz (+- {cfg.window_tolerance:.0%}); "
            f"a study of {dvl_hz:.3g} Hz DVL missions sets ingest.window={round(cfg.imu_rate_hz / dvl_hz)}",
        )
    return m


def _check_intervals(paths: dict[str, Path], t_imu: np.ndarray, t_dvl: np.ndarray, cfg: IngestConfig, m: int) -> None:
    """Raise RawLogError when a model interval (t_{k-m}, t_k] holds too few or too many IMU samples (a DVL
    dropout or a doubled epoch); t_imu at imu_rate_hz by now."""
    counts = np.searchsorted(t_imu, t_dvl[m:], side="right") - np.searchsorted(t_imu, t_dvl[:-m], side="right")
    lo, hi = cfg.window * (1 - cfg.window_tolerance), cfg.window * (1 + cfg.window_tolerance)
    off = (counts < lo) | (counts > hi)
    if off.any():
        k = int(np.argmax(off)) + m
        raise RawLogError(
            paths["DVL"],
            f"interval ({t_dvl[k - m]:.6g}, {t_dvl[k]:.6g}] s of "
            f"{t_dvl[k] - t_dvl[k - m]:.6g} s holds {counts[k - m]} IMU samples, "
            f"expected window={cfg.window} +- {cfg.window_tolerance:.0%} "
            "(a DVL dropout or a doubled epoch?)",
            k + 2,
        )


# ---------------------------------------------------------------- alignment


def _align(
    imu: np.ndarray, dvl: np.ndarray, gt: np.ndarray, window: int, fault: np.ndarray, m: int = 1
) -> pd.DataFrame:
    """Return the canonical table: DVL epochs k >= m (an invalid one's vector NaN), GT at t_k, IMU resampled
    over the model's interval (t_{k-m}, t_k], m the DVL's rate over the model's (epochs k < m have none)."""
    t = dvl[:, 0]
    n = len(t) - m
    frac = np.arange(1, window + 1) / window
    tau = t[:-m, None] + frac[None, :] * (t[m:] - t[:-m])[:, None]  # (n, window)
    tau[:, -1] = t[m:]  # exactly t_k, not t_k +- 1 ulp
    windows = np.stack([np.interp(tau.ravel(), imu[:, 0], imu[:, c]) for c in range(1, 7)])  # (6, n*window)
    windows = windows.reshape(6, n, window).transpose(1, 0, 2).reshape(n, 6 * window)  # channel-major

    gt_at = np.column_stack([np.interp(t[m:], gt[:, 0], gt[:, c]) for c in range(1, 9)])
    # Yaw jumps by 2 pi at the wrap; interpolate the unwrapped angle and wrap back to the file's range.
    yaw = np.interp(t[m:], gt[:, 0], np.unwrap(gt[:, 9]))
    yaw = np.mod(yaw, 2 * np.pi) if gt[:, 9].min() >= 0 else np.mod(yaw + np.pi, 2 * np.pi) - np.pi

    valid = fault[m:] == ""
    v = np.where(valid[:, None], dvl[m:, 1:4], np.nan)
    values = np.column_stack([t[m:], v, gt_at, yaw, windows])
    table = pd.DataFrame(values, columns=["t_s", "dvl_x", "dvl_y", "dvl_z", *GT_TABLE_COLUMNS, *window_columns(window)])
    table.insert(0, "epoch", np.arange(m, n + m, dtype=np.int64))
    table.insert(5, "dvl_valid", valid)
    table.insert(6, "dvl_fault", fault[m:].astype(str))
    return table
