"""The GT's clock against the DVL's: the time offsets of the logged GT attitude and GT position at which they
describe the vehicle at a DVL epoch.

The navigation rotates each body velocity by the GT attitude of its epoch and scores the track against the GT
position there. A GT stamped late by a few tenths of a second costs every track alike, aided or not: the
rotation is off by the yaw turned in that time, the truth by the velocity's change. The offsets are the pair
(a, b) that fits the DVL best to the GT, in the least squares of the horizontal

    C_nb(att(t + a)) v_dvl(t) - v_gt(t + b)

over every valid DVL epoch of the missions given, on a grid of STEP_S within +- max_s. The GT position follows
the GT velocity's clock: the central difference of the position against the GT velocity on the nine real logs
fits best at a lag of -0.1 .. +0.1 s. On the simulator both offsets come out 0: its GT is the truth of each
epoch. A fold measures them on every mission but its test one, as everything it fits.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from stbeamsnet.errors import InputError
from stbeamsnet.frames import rotation_nb

STEP_S = 0.1  # the grid's resolution: at a turn rate of 0.1 rad/s and 2 m/s, 0.05 s off costs 1 cm/s
NEEDS = ("t_s", "dvl_x", "dvl_y", "dvl_z", "dvl_valid", "gt_vn", "gt_ve", "gt_roll", "gt_pitch", "gt_yaw")


@dataclass(frozen=True)
class ClockOffsets:
    attitude_s: float = 0.0  # the GT attitude logged at t + attitude_s is the vehicle's at DVL time t [s]
    position_s: float = 0.0  # the GT position and velocity logged at t + position_s are the vehicle's at t [s]
    missions: tuple[str, ...] = ()  # the missions they were measured on (none: not measured, 0 and 0)


def grid(max_s: float) -> np.ndarray:
    """Return the candidate offsets -max_s .. +max_s [s] in steps of STEP_S."""
    n = int(round(max_s / STEP_S))
    return np.arange(-n, n + 1) * STEP_S


def interpolated(t: np.ndarray, t_s: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Return the columns of `values` (T, C) at times t, linearly interpolated in t_s."""
    return np.column_stack([np.interp(t, t_s, values[:, c]) for c in range(values.shape[1])])


def gt_attitude(table: pd.DataFrame) -> np.ndarray:
    """Return the GT roll, pitch and yaw (T, 3) [rad] with the yaw unwrapped, so that it interpolates across +-pi."""
    attitude = table[["gt_roll", "gt_pitch", "gt_yaw"]].to_numpy(np.float64).copy()
    attitude[:, 2] = np.unwrap(attitude[:, 2])
    return attitude


def misfit_surface(path: Path, max_s: float) -> tuple[np.ndarray, int] | None:
    """Return the sum of squared horizontal misfits [m^2/s^2] (A, B) of a mission's valid DVL epochs at every
    attitude offset (rows) and position offset (columns) of `grid`, and the epochs summed; None when the mission
    lacks a column or is too short for the offsets."""
    table = pd.read_parquet(path)
    if not set(NEEDS) <= set(table.columns):
        return None
    t_s = table["t_s"].to_numpy(np.float64)
    offsets = grid(max_s)
    used = table["dvl_valid"].to_numpy(bool) & (t_s - t_s[0] >= max_s) & (t_s[-1] - t_s >= max_s)
    if not used.any():
        return None
    t = t_s[used]
    v_dvl = table[["dvl_x", "dvl_y", "dvl_z"]].to_numpy(np.float64)[used]
    v_gt = table[["gt_vn", "gt_ve"]].to_numpy(np.float64)
    attitude = gt_attitude(table)
    shifted_v = np.stack([interpolated(t + b, t_s, v_gt) for b in offsets], axis=1)  # (N, B, 2)
    out = np.zeros((len(offsets), len(offsets)))
    for i, a in enumerate(offsets):
        rotated = np.einsum("nij,nj->ni", rotation_nb(*interpolated(t + a, t_s, attitude).T), v_dvl)[:, None, :2]
        out[i] = np.sum((rotated - shifted_v) ** 2, axis=(0, 2))
    return out, int(used.sum())


def clock_offsets(surfaces: dict[str, tuple[np.ndarray, int] | None], max_s: float) -> ClockOffsets:
    """Return the offsets of least misfit over the missions' `misfit_surface`s (those not None), or zeros when no
    mission can measure them; raise InputError when the best lies on the bound, which a real offset would pass."""
    measured = {m: s for m, s in surfaces.items() if s is not None}
    if not measured:
        return ClockOffsets()
    total = sum(s for s, _ in measured.values())
    i, j = np.unravel_index(int(np.argmin(total)), total.shape)
    offsets = grid(max_s)
    a, b = float(np.round(offsets[i], 6)), float(np.round(offsets[j], 6))
    if max(abs(a), abs(b)) >= max_s - STEP_S / 2:
        raise InputError(
            f"the GT attitude and position fit the DVL best {a:+.1f} and {b:+.1f} s later, at the bound of "
            f"navigate.max_clock_offset_s={max_s} (missions {', '.join(measured)}): raise it, or check the logs' clocks"
        )
    return ClockOffsets(attitude_s=a, position_s=b, missions=tuple(measured))


def rms_misfit(surfaces: dict[str, tuple[np.ndarray, int] | None], max_s: float, offsets: ClockOffsets) -> float:
    """Return the RMS horizontal misfit [m/s] of the missions' DVL at `offsets` (0 and 0 for the logs as stamped)."""
    measured = [s for s in surfaces.values() if s is not None]
    if not measured:
        return float("nan")
    at = grid(max_s)
    i, j = (int(np.argmin(np.abs(at - x))) for x in (offsets.attitude_s, offsets.position_s))
    return float(np.sqrt(sum(s[i, j] for s, _ in measured) / sum(n for _, n in measured)))
