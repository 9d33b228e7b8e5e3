"""Faulty measurements in well-formed logs: invalid DVL epochs, which are real outages, and faulty IMU channels.

A DVL that loses bottom lock keeps reporting epochs, with empty or NaN cells, its output format's
invalid-measurement sentinel (-32768 mm/s in Teledyne RDI's PD0/PD4/PD6 outputs, -32.768 once in m/s),
a zero vector while the vehicle moves, its last vector again and again (a stale output: a measured velocity
never repeats to the last digit for long), or a value no vehicle reaches within one epoch. Those epochs are
real outages: the ingested table marks them (`dvl_valid`, `dvl_fault`; the vector is NaN) and the dataset
stage never makes one a target, a measured past vector or a scored epoch, and drops every window that
would need one. `ingest.invalid_dvl=refuse` refuses such a mission instead. A vector offset by a step bias
the IMU did not see is found by innovation.py ('bias', after the checks here).

A faulty IMU channel (frozen, stuck at its saturation value, rates or specific force that disagree with
the ground truth and gravity) corrupts every window it touches, so it always refuses the mission, naming
the file, the channel and the lines.

The checks take the `ingest` settings (`IngestConfig`) as `cfg`; every threshold is a key there.
`benchmarks/validity_flags.py` prints what each check flags on the real logs.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.data.rawfiles import IMU_COLUMNS
from stbeamsnet.errors import InputError, RawLogError

DVL_FAULTS = ("nan", "sentinel", "zero", "stale", "jump", "bias")  # the checks' order; an epoch gets the first failed
IMU_CHECKS = ("frozen", "saturated", "acc_norm", "gyro_gt")
GT_ANGLES = {"roll": 7, "pitch": 8, "yaw": 9}  # GT column of the attitude angle each gyro axis turns


# ---------------------------------------------------------------- DVL epochs


def dvl_value_faults(v: np.ndarray, sentinels: tuple[float, ...], tol: float) -> np.ndarray:
    """Return each epoch's fault (N,) from its values alone: 'nan' (empty, NaN or inf), 'sentinel' or ''."""
    fault = np.full(len(v), "", dtype="<U8")
    sentinel = np.zeros(len(v), dtype=bool)
    for s in sentinels:
        sentinel |= (np.abs(v - s) <= tol).any(axis=1)
    fault[sentinel] = "sentinel"
    fault[~np.isfinite(v).all(axis=1)] = "nan"
    return fault


def dvl_motion_faults(t: np.ndarray, v: np.ndarray, fault: np.ndarray, gt_speed: np.ndarray, cfg) -> np.ndarray:
    """Return `fault` with 'zero' (a zero vector while the GT speed says the vehicle moves), 'stale' and 'jump'
    added."""
    fault = fault.copy()
    ok = fault == ""
    speed = np.linalg.norm(np.where(ok[:, None], v, 0.0), axis=1)
    fault[ok & (speed < cfg.dvl_zero_mps) & (gt_speed > cfg.moving_speed_mps)] = "zero"
    fault[stale(t, v, fault == "", cfg.max_stale_s)] = "stale"  # before the jumps: a stale vector is no reference
    fault[jumps(t, v, fault == "", cfg.dvl_max_jump_mps)] = "jump"
    return fault


def stale(t: np.ndarray, v: np.ndarray, ok: np.ndarray, max_stale_s: float) -> np.ndarray:
    """Return True for the epochs that repeat the vector of the valid epoch before them exactly, in a run that
    holds one vector for max_stale_s or longer (from the epoch that measured it to its last repeat)."""
    repeat = np.zeros(len(t), dtype=bool)
    repeat[1:] = ok[1:] & ok[:-1] & (v[1:] == v[:-1]).all(axis=1)
    out = np.zeros(len(t), dtype=bool)
    for first, last in runs(repeat):
        if t[last] - t[first - 1] >= max_stale_s:
            out[first : last + 1] = True
    return out


def jumps(t: np.ndarray, v: np.ndarray, ok: np.ndarray, max_jump_mps: float, anchor_n: int = 5) -> np.ndarray:
    """Return True for the epochs that differ by more than max_jump_mps from the last accepted epoch.

    The reference is anchored, at the start, after invalid epochs and after 3 jumps in a row, on the
    median of the next `anchor_n` valid epochs: a spike there is flagged rather than taken as the
    reference, and a velocity that changed during an outage is not a jump.
    """
    idx = np.flatnonzero(ok)
    out = np.zeros(len(t), dtype=bool)
    ref, flagged = None, 0
    for pos, i in enumerate(idx):
        if ref is None or not ok[i - 1] or flagged >= 3:
            far = np.linalg.norm(v[i] - np.median(v[idx[pos : pos + anchor_n]], axis=0)) > max_jump_mps
        else:
            far = np.linalg.norm(v[i] - v[ref]) > max_jump_mps
        out[i] = far
        ref, flagged = (ref, flagged + 1) if far else (i, 0)
    return out


def runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """Return [(first, last), ...] of the runs of True in a boolean array."""
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(edges == 1).tolist(), (np.flatnonzero(edges == -1) - 1).tolist()))


def fault_counts(fault) -> dict[str, int]:
    """Return the number of epochs of each DVL fault, every fault named."""
    fault = np.asarray(fault)
    return {name: int((fault == name).sum()) for name in DVL_FAULTS}


def invalid_summary(counts: dict[str, dict[str, int]]) -> str:
    """Return one line of invalid DVL epochs per mission: 'Trajectory1 0, Trajectory3 20 (sentinel 20), ...'."""
    parts = []
    for mission, by_check in counts.items():
        detail = ", ".join(f"{k} {n}" for k, n in by_check.items() if n)
        parts.append(f"{mission} {sum(by_check.values())}" + (f" ({detail})" if detail else ""))
    return "; ".join(parts)


def check_dvl(path: Path, dvl: np.ndarray, fault: np.ndarray, gt_speed: np.ndarray, cfg) -> None:
    """Raise RawLogError under invalid_dvl=refuse when an epoch is invalid, or when too few epochs are valid."""
    invalid = fault != ""
    counts = ", ".join(f"{k} {n}" for k, n in fault_counts(fault).items() if n)
    if cfg.invalid_dvl == "refuse" and invalid.any():
        first, last = runs(invalid)[0]
        last = first + int(np.argmax(np.append(fault[first : last + 1] != fault[first], True))) - 1
        raise RawLogError(
            path,
            f"{_epochs(last - first + 1)} with {_dvl_problem(dvl, fault, first, last, gt_speed, cfg)}; "
            f"{_epochs(int(invalid.sum()), 'invalid DVL')} in all ({counts}); refused as ingest.invalid_dvl=refuse "
            "(mask treats them as outages)",
            (first + 2, last + 2),
        )
    n_valid = int((~invalid[1:]).sum())  # epoch 0 has no IMU interval and is never a sample
    if n_valid < cfg.min_epochs:
        raise RawLogError(
            path,
            f"only {n_valid} of {len(fault) - 1} DVL epochs are valid ({counts}), "
            f"a mission needs at least min_epochs={cfg.min_epochs}",
        )


def _epochs(n: int, what: str = "DVL") -> str:
    return f"{n} {what} epoch{'s' if n != 1 else ''}"


def _dvl_problem(dvl: np.ndarray, fault: np.ndarray, first: int, last: int, gt_speed: np.ndarray, cfg) -> str:
    """Return what is wrong with DVL rows first..last, which share one fault."""
    v = dvl[first : last + 1, 1:4]
    kind = fault[first]
    if kind == "nan":
        return "empty, NaN or infinite velocity cells"
    if kind == "sentinel":
        hit = next(s for s in cfg.dvl_sentinels_mps if (np.abs(v - s) <= cfg.dvl_sentinel_tol_mps).any())
        return (
            f"{hit:g}, the invalid-measurement sentinel of DVL outputs (RDI PD0: -32768 mm/s), "
            "not a velocity nor a unit problem: the DVL lost bottom lock"
        )
    if kind == "zero":
        return (
            f"a zero vector while the GT speed is {gt_speed[first : last + 1].min():.3g} m/s or more "
            f"(dvl_zero_mps={cfg.dvl_zero_mps}, moving_speed_mps={cfg.moving_speed_mps})"
        )
    if kind == "bias":
        return (
            f"a velocity change the IMU did not see (innovation beyond the chi-square limit at bias_alpha="
            f"{cfg.bias_alpha:g}, confirmed over bias_confirm={cfg.bias_confirm} epochs): a DVL step bias or drift"
        )
    if kind == "stale":
        return (
            f"the vector {_vector(dvl[first - 1, 1:4])} m/s of line {first + 1} repeated exactly for "
            f"{dvl[last, 0] - dvl[first - 1, 0]:.3g} s, max_stale_s={cfg.max_stale_s}: a stale DVL output"
        )
    before = np.flatnonzero(fault[:first] == "")
    prev = f" from {_vector(dvl[before[-1], 1:4])}" if len(before) else ""
    return (
        f"a jump to {_vector(v[0])}{prev} m/s, more than dvl_max_jump_mps={cfg.dvl_max_jump_mps} per epoch, "
        "which no vehicle does"
    )


def _vector(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:.3g}" for x in v) + ")"


# ---------------------------------------------------------------- IMU channels


@dataclass(frozen=True)
class Finding:
    """A faulty stretch of one IMU channel: which check, where, what, and how many DVL intervals it touches."""

    check: str
    path: Path
    lines: tuple[int, int]
    problem: str
    epochs: int

    def error(self) -> RawLogError:
        return RawLogError(self.path, self.problem, self.lines)


def imu_findings(
    path: Path, imu: np.ndarray, t_dvl: np.ndarray, gt: np.ndarray, cfg, names: list[str] = IMU_COLUMNS
) -> list[Finding]:
    """Return every faulty stretch of the IMU log, in the order of IMU_CHECKS (empty when the log is sound);
    `names`: the IMU's columns as the layout names them."""
    t = imu[:, 0]
    first_row = np.searchsorted(t, t_dvl, side="right")  # interval k (t_{k-1}, t_k] holds rows [k-1] .. [k] - 1

    def epochs(rows: np.ndarray) -> int:
        k = np.searchsorted(t_dvl, t[rows], side="left")
        return int(len(np.unique(k[(k >= 1) & (k < len(t_dvl))])))

    out = []
    for c in range(1, 7):
        out += _frozen(path, t, imu[:, c], names[c], cfg.max_frozen_s, epochs)
    for c in range(1, 7):
        out += _saturated(path, t, imu[:, c], names[c], cfg.max_saturated_s, epochs)
    out += _acc_norm(path, imu, t_dvl, first_row, cfg, names)
    out += _gyro_gt(path, imu, t_dvl, gt, first_row, cfg, names)
    return out


def constant_runs(x: np.ndarray) -> list[tuple[int, int]]:
    """Return [(first, last), ...] of the runs of two or more exactly equal consecutive values."""
    same = np.zeros(len(x), dtype=bool)
    same[1:] = x[1:] == x[:-1]
    return [(first - 1, last) for first, last in runs(same)]


def _frozen(path, t, x, name, max_s, epochs) -> list[Finding]:
    out = []
    for first, last in constant_runs(x):
        if t[last] - t[first] > max_s:
            extreme = x[first] in (x.max(), x.min()) and x.max() > x.min()
            out.append(
                Finding(
                    "frozen",
                    path,
                    (first + 2, last + 2),
                    f"{name} stays exactly {x[first]:.6g} for {t[last] - t[first]:.4g} s, longer than "
                    f"max_frozen_s={max_s}: a frozen channel"
                    + ("; it is the channel's extreme, stuck at its saturation value?" if extreme else ""),
                    epochs(np.arange(first, last + 1)),
                )
            )
    return out


def _saturated(path, t, x, name, max_s, epochs) -> list[Finding]:
    """A clipped channel piles up at its limit: its extreme value is held longer than max_s in all and is more
    than twice as common as the next value. An unclipped tail thins out towards its extreme, however coarsely
    the log quantises it (the simulator's 4 decimals put a steady turn's gyro z at its minimum 14 times)."""
    if x.max() == x.min():
        return []  # a constant channel: frozen says it
    dt = float(np.median(np.diff(t)))
    _, counts = np.unique(x, return_counts=True)
    out = []
    for word, extreme, n_next in (("largest", x.max(), counts[-2]), ("smallest", x.min(), counts[1])):
        rows = np.flatnonzero(x == extreme)
        if len(rows) * dt > max_s and len(rows) > 2 * n_next:
            out.append(
                Finding(
                    "saturated",
                    path,
                    (int(rows[0]) + 2, int(rows[-1]) + 2),
                    f"{name} sits at exactly its {word} value {extreme:.6g} in {len(rows)} samples "
                    f"({len(rows) * dt:.3g} s in all), more than max_saturated_s={max_s}: "
                    "stuck at its saturation value",
                    epochs(rows),
                )
            )
    return out


def interval_means(values: np.ndarray, first_row: np.ndarray) -> np.ndarray:
    """Return the mean of `values` (rows, ...) over each DVL interval's raw rows, (len(first_row) - 1, ...)."""
    total = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(values, axis=0)])
    count = np.maximum(np.diff(first_row), 1).reshape(-1, *([1] * (values.ndim - 1)))
    return (total[first_row[1:]] - total[first_row[:-1]]) / count


def acc_norm_by_interval(imu: np.ndarray, first_row: np.ndarray) -> np.ndarray:
    """Return the mean |ACC| [m/s^2] over each DVL interval."""
    return interval_means(np.linalg.norm(imu[:, 1:4], axis=1), first_row)


def _acc_norm(path, imu, t_dvl, first_row, cfg, names) -> list[Finding]:
    lo, hi = cfg.acc_norm_interval_range_mps2
    norm = acc_norm_by_interval(imu, first_row)
    outside = (norm < lo) | (norm > hi)
    out = []
    inside = interval_means(imu[:, 1:4], first_row)[~outside].mean(axis=0) if (~outside).any() else np.zeros(3)
    for a, b in runs(outside):
        during = imu[first_row[a] : first_row[b + 1], 1:4].mean(axis=0)
        c = int(np.argmax(np.abs(during - inside)))  # the axis that moved most explains the norm
        out.append(
            Finding(
                "acc_norm",
                path,
                (int(first_row[a]) + 2, int(first_row[b + 1]) + 1),
                f"mean |ACC| over t = {t_dvl[a]:.6g} .. {t_dvl[b + 1]:.6g} s is {norm[a : b + 1].min():.4g} .. "
                f"{norm[a : b + 1].max():.4g} m/s^2, outside acc_norm_interval_range_mps2=[{lo}, {hi}] around gravity; "
                f"{names[1 + c]} moved most ({inside[c]:.3g} elsewhere, {during[c]:.3g} here)",
                b - a + 1,
            )
        )
    return out


def gyro_gt_ratios(imu: np.ndarray, t_dvl: np.ndarray, gt: np.ndarray, window_s: float, min_rate_radps: float):
    """Return [(axis, first interval, last interval, RMS gyro, RMS GT rate), ...] per window where the GT rate counts.

    The GT attitude's rate over each DVL interval against the mean gyro over it, per axis (x: roll,
    y: pitch, z: yaw); RMS, not signs, since the GT attitude's sign conventions are not documented.
    """
    first_row = np.searchsorted(imu[:, 0], t_dvl, side="right")
    gyro = interval_means(imu[:, 4:7], first_row)  # (n, 3)
    n = len(gyro)
    m = max(1, round(window_s / float(np.median(np.diff(t_dvl)))))
    starts = list(range(0, n, m))
    if len(starts) > 1 and n - starts[-1] < m / 2:
        starts.pop()  # a short tail joins the window before it
    bounds = list(zip(starts, [*starts[1:], n]))
    out = []
    for axis, col in enumerate(GT_ANGLES.values()):
        rate = np.diff(np.interp(t_dvl, gt[:, 0], np.unwrap(gt[:, col]))) / np.diff(t_dvl)
        for a, b in bounds:
            rms_gt = float(np.sqrt(np.mean(rate[a:b] ** 2)))
            if rms_gt >= min_rate_radps:
                out.append((axis, a, b - 1, float(np.sqrt(np.mean(gyro[a:b, axis] ** 2))), rms_gt))
    return out


def _gyro_gt(path, imu, t_dvl, gt, first_row, cfg, names) -> list[Finding]:
    lo, hi = cfg.gyro_gt_ratio_range
    out = []
    for axis, a, b, rms_gyro, rms_gt in gyro_gt_ratios(imu, t_dvl, gt, cfg.gyro_gt_window_s, cfg.min_gt_rate_radps):
        ratio = rms_gyro / rms_gt
        if lo <= ratio <= hi:
            continue
        hint = "is the channel in deg/s?" if 15 < ratio < 250 else "a faulty, mis-scaled or mislabelled gyro axis?"
        out.append(
            Finding(
                "gyro_gt",
                path,
                (int(first_row[a]) + 2, int(first_row[b + 1]) + 1),
                f"RMS of {names[4 + axis]} over t = {t_dvl[a]:.6g} .. {t_dvl[b + 1]:.6g} s is {ratio:.3g} times "
                f"the RMS GT {list(GT_ANGLES)[axis]} rate (allowed {lo} .. {hi}); {hint}",
                b - a + 1,
            )
        )
    return out


# ---------------------------------------------------------------- the dataset stage's view


def epoch_validity(table: pd.DataFrame, source) -> np.ndarray:
    """Return the canonical table's per-epoch DVL validity (N,) bool."""
    if "dvl_valid" not in table.columns:
        raise InputError(
            f"{source}: no dvl_valid column, written by an older ingest stage; rerun it (dvc repro ingest)"
        )
    return table["dvl_valid"].to_numpy(dtype=bool)


def usable_rows(valid: np.ndarray, lookback: np.ndarray) -> np.ndarray:
    """Return True for the rows r whose epochs r - lookback[r] .. r are all valid (and exist)."""
    n = len(valid)
    invalid_before = np.concatenate([[0], np.cumsum(~valid)])  # invalid epochs among rows < i
    first = np.arange(n) - np.asarray(lookback)
    inside = first >= 0
    first = np.clip(first, 0, None)
    return inside & (invalid_before[np.arange(n) + 1] - invalid_before[first] == 0)
