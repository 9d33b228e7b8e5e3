"""Levelling: the vehicle's acceleration with gravity removed, from the IMU and old DVL vectors.

The accelerometer measures specific force f = a - g_b, where g_b is gravity in the body frame. Along track
the vehicle's own acceleration is a few cm/s^2, while a pitch of 1 degree puts 17 cm/s^2 of gravity on
the x axis: without an attitude, f_x says almost nothing about the speed change (on the real logs its
correlation with the DVL change is -0.25 .. +0.28, `benchmarks/velocity_change.py`). A levelling filter
estimates g_b from the IMU itself, as an AHRS does:

    g_b' = -omega x g_b + (m - g_b) / tau,    m = -f + omega x v

The gyro rotates the estimate (a fixed vector seen from the turning body), and a low-pass of time
constant tau_s pulls it towards what the accelerometer reads once the transport (centripetal) term
omega x v is taken off, i.e. towards gravity wherever the vehicle's mean acceleration over tau_s is
small. The channel the network gets is a = f + g_b, the acceleration the DVL change follows
(dv/dt = a - omega x v). For the first tau_s seconds the time constant is the time since the start.

Honesty of the inputs: v is the *measured* DVL vector of `dvl_age_s` epochs earlier (held across invalid
epochs). With dvl_age_s >= the longest outage scored (`horizon.max_s`), no window ever holds anything
computed from a vector measured during its own outage, nor from a target.

Axes: the filter needs the IMU and DVL axes to form one right-handed body frame. Some exports do not
(the Snapir logs' IMU y axis is mirrored against the DVL's). `axes` multiplies the acc and gyro axes by
signs before filtering; left empty, it takes, of the 8 sign patterns, the one whose acceleration best follows
the change of the measured DVL vectors (the noisy vectors, never the clean targets): a property of how the
sensors are mounted, one per dataset. Each mission is levelled with the pattern the other missions choose, its
fold's training side, and those choices must agree (choose_axes); on the real logs each mission alone picks
the same one (`benchmarks/velocity_change.py`). The channel is written in the DVL's axes.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np

from stbeamsnet.errors import ConfigError

PATTERNS = [tuple(float(s) for s in p) for p in itertools.product((1, -1), repeat=3)]  # (1, 1, 1) first


@dataclass(frozen=True)
class LevellingConfig:
    tau_s: float = 30.0  # time constant of the pull towards the accelerometer's gravity
    dvl_age_s: int = 60  # epochs between the DVL vector used and the IMU sample (>= horizon.max_s)
    axes: tuple[int, ...] = ()  # signs of the IMU x, y, z axes against the DVL's; (): chosen from the data


def check_levelling(cfg: LevellingConfig) -> None:
    """Raise ConfigError naming the dataset.levelling key that no filter can use."""
    if not cfg.tau_s > 0:
        raise ConfigError(f"dataset.levelling.tau_s must be > 0, got {cfg.tau_s}")
    if cfg.dvl_age_s < 1:
        raise ConfigError(f"dataset.levelling.dvl_age_s must be >= 1, got {cfg.dvl_age_s}")
    if cfg.axes and (len(cfg.axes) != 3 or any(s not in (1, -1) for s in cfg.axes)):
        raise ConfigError(f"dataset.levelling.axes must be [] or three signs (1 or -1), got {list(cfg.axes)}")


def gravity(f: np.ndarray, omega: np.ndarray, v: np.ndarray, dt: np.ndarray, tau_s: float) -> np.ndarray:
    """Return the filter's gravity estimate g_b (T, 3) at each IMU sample of one mission.

    f, omega: (T, 3) specific force [m/s^2] and angular rate [rad/s]; v: (T, 3) the DVL vector the filter
    may use at each sample [m/s]; dt: (T,) each sample's step [s]. Starts from -f of the first sample.
    """
    m = (-f + np.cross(omega, v)).tolist()
    w = omega.tolist()
    gx, gy, gz = m[0]
    out = np.empty((len(f), 3))
    t = 0.0
    for i, step in enumerate(np.asarray(dt, dtype=np.float64).tolist()):  # a recursion: plain floats are fastest
        t += step
        wx, wy, wz = w[i]
        mx, my, mz = m[i]
        gain = step / min(tau_s, t)
        gx, gy, gz = (
            gx - step * (wy * gz - wz * gy) + gain * (mx - gx),
            gy - step * (wz * gx - wx * gz) + gain * (my - gy),
            gz - step * (wx * gy - wy * gx) + gain * (mz - gz),
        )
        out[i] = gx, gy, gz
    return out


def aged_vectors(v_measured: np.ndarray, valid: np.ndarray, age: int) -> np.ndarray:
    """Return, per DVL interval k (T, 3), the measured vector of epoch k - 1 - age (the last valid one up to it;
    the first valid one before that): what the filter may use over (t_{k-1}, t_k]."""
    held = np.asarray(v_measured, dtype=np.float64).copy()
    valid = np.asarray(valid, dtype=bool)
    if not valid.any():
        return np.zeros_like(held)
    last = np.maximum.accumulate(np.where(valid, np.arange(len(valid)), -1))  # the newest valid epoch up to each
    held = held[np.where(last >= 0, last, np.flatnonzero(valid)[0])]
    return held[np.clip(np.arange(len(held)) - 1 - age, 0, None)]


def levelled(windows: np.ndarray, v_aged: np.ndarray, interval_s: np.ndarray, signs, tau_s: float) -> np.ndarray:
    """Return the levelled acceleration a = f + g_b (T, window, 3) of one mission's IMU windows (T, window, 6),
    row k the interval (t_{k-1}, t_k], with v_aged (T, 3) the vector the filter uses over interval k and
    interval_s (T,) each interval's length; axes multiplied by signs, in the DVL's axes."""
    T, window, _ = windows.shape
    s = np.asarray(signs, dtype=np.float64)
    f = np.nan_to_num(windows[:, :, 0:3].reshape(-1, 3)) * s
    omega = np.nan_to_num(windows[:, :, 3:6].reshape(-1, 3)) * s
    v = np.repeat(v_aged, window, axis=0)
    dt = np.repeat(np.nan_to_num(interval_s) / window, window)
    return (f + gravity(f, omega, v, dt, tau_s)).reshape(T, window, 3)


def tracking_error(windows, a, signs, v_measured, valid, interval_s) -> float:
    """Return the sum of squares over x and y of the measured DVL change per second minus its forecast from a,
    mean(a - omega x v_{k-1}) over each interval (t_{k-1}, t_k] whose two ends are valid."""
    ok = np.asarray(valid[1:], bool) & np.asarray(valid[:-1], bool) & (interval_s[1:] > 0)
    omega = np.nan_to_num(windows[1:, :, 3:6]).mean(axis=1) * np.asarray(signs)
    change = a[1:].mean(axis=1) - np.cross(omega, v_measured[:-1])
    dv = np.diff(v_measured, axis=0) / np.where(interval_s[1:] > 0, interval_s[1:], 1.0)[:, None]
    return float(np.sum((dv[ok, :2] - change[ok, :2]) ** 2))


def choose_axes(
    missions: list[tuple], cfg: LevellingConfig, names: list[str] | None = None
) -> tuple[tuple[float, ...], dict]:
    """Return the sign pattern to use and each pattern's tracking error summed over `missions`, a list of
    (windows, v_measured, valid, interval_s), one per mission, named by `names`.

    A mission's fold trains on the other missions alone, so each mission gets the pattern the others choose, and
    as the windows hold one pattern those choices must agree: a test mission's vectors, its outage epochs
    included, never choose the pattern it is scored with. With one mission there is no fold, and it chooses."""
    if cfg.axes:
        return tuple(float(s) for s in cfg.axes), {}
    errors = {
        signs: [
            tracking_error(w, levelled(w, aged_vectors(v, ok, cfg.dvl_age_s), dt, signs, cfg.tau_s), signs, v, ok, dt)
            for w, v, ok, dt in missions
        ]
        for signs in PATTERNS
    }
    names = names or [f"mission {i + 1}" for i in range(len(missions))]
    if len(missions) == 1:
        others = [min(PATTERNS, key=lambda p: errors[p][0])]
    else:
        others = [
            min(PATTERNS, key=lambda p: sum(e for j, e in enumerate(errors[p]) if j != i)) for i in range(len(missions))
        ]
    if len(set(others)) > 1:
        picks = ", ".join(f"without {name}: {label(p)}" for name, p in zip(names, others))
        raise ConfigError(
            f"dataset.levelling.axes: the missions disagree on the IMU axes' signs against the DVL's ({picks}): "
            "set dataset.levelling.axes to how the sensors are mounted, e.g. [1, -1, 1]"
        )
    return others[0], {label(p): sum(e) for p, e in errors.items()}


def label(signs) -> str:
    """Return a sign pattern as the summary writes it, e.g. '+1 -1 +1'."""
    return " ".join(f"{s:+.0f}" for s in signs)
