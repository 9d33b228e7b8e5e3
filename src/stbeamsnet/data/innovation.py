"""DVL step bias: the epochs whose innovation against the IMU-propagated velocity fails a chi-square test.

A DVL whose output steps by a constant offset (a beam's bias after a re-lock, a wrong sound speed) passes the
value checks of validity.py: each vector is plausible, only its change at the step is one the IMU did not see.
A Kalman filter of the body velocity at the DVL epochs (kept diagonal, as evaluation/kalman.py) carries the
state over each interval with the IMU, dv/dt = a - omega x v with a = f + g_b the levelled acceleration
(levelling.py), and tests each valid vector: d = v_dvl - v_pred, S = P_pred + R, failed when d^T S^-1 d exceeds
the chi-square quantile (3 dof) at `bias_alpha`. An interval adds q + (c |theta|)^2 to P, |theta| the angle it
turns (the real logs' prediction errs most in turns), and (2m - 1) beta at the m-th interval without an update,
beta = (bias_accel_mps2 dt)^2: kalman.py's m q + m^2 beta, which keeps the test honest after an outage.

A failed vector never updates the filter. It opens a run, judged as a whole against a second hypothesis, that
the DVL stepped by the failed innovation: a filter updated with v_dvl less that offset. The run ends
- as a transient (cleared) when a vector passes the first filter's test and fits it no worse than the step's:
  a spike, or a turn whose start the IMU saw late;
- at `bias_confirm` vectors (the failed one included) as a step bias if each later one passes the step's test:
  from then on the offset is carried, every epoch is flagged and the corrected vectors update the filter, until
  a later run confirms a step back to no offset;
- at `bias_confirm` vectors as a DVL that left the IMU (a drift, a burst, or a manoeuvre the IMU lost) if one
  fits neither: the run is flagged and the filter restarts on the DVL, so nothing is flagged forever.

Limits (`benchmarks/bias_flags.py` prints them on the real logs): a step is found when it fails the one-interval
test, about 5.5 sqrt(S) (0.26 m/s on x off turns with the defaults); one that comes in a hard turn, in an outage
or before the first epoch becomes the reference. A drift is followed as motion while its rate per epoch stays
inside the one-interval spread (the levelled IMU cannot tell a slow change of velocity from a tilt of its own
gravity estimate); it is flagged only in part, where some event makes the lagging innovation fail.

Timing: the IMU axes' signs against the DVL's (Snapir: +1 -1 +1) and the DVL's lead over the IMU clock (Snapir:
about 0.5 s, the simulator 0) are `bias_axes` and `bias_lag_s`; left empty, each mission takes the pair whose
one-interval prediction of its valid vectors errs least.
"""

from __future__ import annotations

import numpy as np

from stbeamsnet.data.levelling import PATTERNS, gravity
from stbeamsnet.errors import ConfigError

SEARCH_S = 0.05  # the IMU sample period the axis patterns are ranked at: a fifth of the filter's cost at 100 Hz
SEARCH_KEEP = 3  # the best-ranked patterns judged again at the IMU's own rate
LAGS_S = tuple(i / 10 for i in range(11))  # the DVL leads over the IMU clock tried when bias_lag_s is null [s]


def check_bias(cfg) -> None:
    """Raise ConfigError naming the ingest.bias_* key the test cannot use."""
    if not 0 <= cfg.bias_alpha < 1 or cfg.bias_confirm < 2 or not cfg.bias_tau_s > 0 or cfg.bias_accel_mps2 < 0:
        raise ConfigError(
            "ingest: needs 0 <= bias_alpha < 1 (0: no test), bias_confirm >= 2, bias_tau_s > 0 and bias_accel_mps2 "
            f">= 0, got {cfg.bias_alpha}, {cfg.bias_confirm}, {cfg.bias_tau_s} and {cfg.bias_accel_mps2}"
        )
    for key in ("bias_r_mps", "bias_q_mps", "bias_turn_mps_per_rad"):
        value = getattr(cfg, key)
        if len(value) != 3 or min(value) < 0 or (key == "bias_r_mps" and min(value) <= 0):
            raise ConfigError(f"ingest.{key} must be three values (x, y, z) >= 0 (bias_r_mps > 0), got {list(value)}")
    if cfg.bias_axes and (len(cfg.bias_axes) != 3 or any(s not in (1, -1) for s in cfg.bias_axes)):
        raise ConfigError(f"ingest.bias_axes must be [] or three signs (1 or -1), got {list(cfg.bias_axes)}")


def bias_faults(t_imu, imu, t_dvl, v_dvl, fault, cfg) -> np.ndarray:
    """Return `fault` (N,) with 'bias' on the valid DVL epochs of a step bias. imu (T, 6): specific force [m/s^2]
    and angular rate [rad/s]; v_dvl (N, 3) [m/s]; cfg: the ingest settings (its bias_* keys; bias_alpha 0: no test)."""
    fault = np.asarray(fault, dtype="<U8").copy()
    if cfg.bias_alpha == 0:  # the test switched off
        return fault
    fault[bias_test(t_imu, imu, t_dvl, v_dvl, fault == "", cfg)[0]] = "bias"
    return fault


def bias_test(t_imu, imu, t_dvl, v_dvl, ok, cfg) -> tuple[np.ndarray, np.ndarray, tuple, float]:
    """Return the flagged epochs (N,), each epoch's statistic (N,; NaN where untested), and the IMU axes' signs and
    the DVL lag [s] used; only the `ok` epochs are measurements."""
    ok = np.asarray(ok, dtype=bool)
    if ok.sum() < 2:
        return np.zeros(len(ok), dtype=bool), np.full(len(ok), np.nan), (), 0.0
    v = np.where(ok[:, None], v_dvl, 0.0)  # an invalid epoch's NaN or sentinel never enters a sum
    signs, lag = choose_timing(t_imu, imu, t_dvl, v, ok, cfg.bias_tau_s, cfg.bias_axes, cfg.bias_lag_s)
    levelled = levelled_imu(t_imu, imu, held_vectors(t_imu, t_dvl, v, ok, lag), signs, cfg.bias_tau_s)
    dv, turned, covered = interval_sums(t_imu, t_dvl, *levelled, lag)
    flags, stat = innovation_test(v, ok, dv, turned, covered, np.diff(t_dvl, prepend=t_dvl[0]), cfg)
    return flags, stat, signs, lag


def levelled_imu(t_imu, imu, v_held, signs, tau_s: float):
    """Return the levelled acceleration a = f + g_b (T, 3) and the rate omega (T, 3), both in the DVL's axes
    (the IMU's times signs), and each sample's step dt (T,); v_held (T, 3): the vector the levelling uses."""
    s = np.asarray(signs, dtype=np.float64)
    f, omega = imu[:, 0:3] * s, imu[:, 3:6] * s
    dt = np.diff(t_imu, prepend=t_imu[0] - np.median(np.diff(t_imu)))
    return f + gravity(f, omega, v_held, dt, tau_s), omega, dt


def interval_sums(t_imu, t_dvl, a, omega, dt, lag_s: float, sums=None):
    """Return per DVL epoch k the velocity change sum(a dt) (N, 3) and the angle sum(omega dt) (N, 3) over the IMU
    samples of (t_{k-1} + lag_s, t_k + lag_s], and whether the IMU covers that interval (N,); row 0: 0, False.
    `sums`: the two running sums, where a search over lags has them already."""
    edges = np.searchsorted(t_imu, t_dvl + lag_s, side="right")
    if sums is None:
        sums = [np.vstack([np.zeros(3), np.cumsum(x * dt[:, None], axis=0)]) for x in (a, omega)]  # row i: to i
    dv, turned = (np.vstack([np.zeros(3), np.diff(c[edges], axis=0)]) for c in sums)
    covered = np.zeros(len(t_dvl), dtype=bool)
    covered[1:] = (t_dvl[:-1] + lag_s >= t_imu[0]) & (t_dvl[1:] + lag_s <= t_imu[-1])
    return dv, turned, covered


def held_vectors(t_imu, t_dvl, v_dvl, ok, lag_s: float) -> np.ndarray:
    """Return (T, 3) the newest valid DVL vector at each IMU sample (before the first: the first valid one)."""
    last = np.maximum.accumulate(np.where(ok, np.arange(len(ok)), -1))
    newest = last[np.clip(np.searchsorted(t_dvl + lag_s, t_imu, side="right") - 1, 0, len(ok) - 1)]
    return v_dvl[np.where(newest >= 0, newest, np.flatnonzero(ok)[0])]


def propagate(v: np.ndarray, dv: np.ndarray, turned: np.ndarray) -> np.ndarray:
    """Return v (..., 3) carried over one interval: plus its levelled change, less its turned angle x v."""
    return v + dv - np.cross(turned, v)


def choose_timing(t_imu, imu, t_dvl, v_dvl, ok, tau_s: float, axes=(), lag_s=None) -> tuple[tuple, float]:
    """Return the IMU axes' signs and the DVL lag [s], those given or of PATTERNS and LAGS_S the pair whose
    one-interval prediction of each valid DVL vector from the valid one before it errs least (sum of squares).

    The levelling filter, a recursion over every IMU sample, is the search's cost: the patterns are ranked on the
    IMU at SEARCH_S first, and the best SEARCH_KEEP are judged at its own rate (ties to the first in PATTERNS)."""
    pairs = np.flatnonzero(ok[1:] & ok[:-1]) + 1
    lags = LAGS_S if lag_s is None else (lag_s,)

    def error(t, x, signs) -> float:
        """The pattern's least prediction error over the lags, on the IMU samples (t, x)."""
        levelled = levelled_imu(t, x, held_vectors(t, t_dvl, v_dvl, ok, 0.0 if lag_s is None else lag_s), signs, tau_s)
        a, omega, dt = levelled
        sums = [np.vstack([np.zeros(3), np.cumsum(y * dt[:, None], axis=0)]) for y in (a, omega)]
        best = (np.inf, 0.0)
        for lag in lags:
            dv, turned, covered = interval_sums(t, t_dvl, *levelled, lag, sums)
            k = pairs[covered[pairs]]
            best = min(best, (float(np.sum((v_dvl[k] - propagate(v_dvl[k - 1], dv[k], turned[k])) ** 2)), lag))
        return best

    patterns = [tuple(float(s) for s in axes)] if axes else list(PATTERNS)
    if len(patterns) > SEARCH_KEEP:
        step = max(1, round(SEARCH_S / float(np.median(np.diff(t_imu)))))
        coarse = [error(t_imu[::step], imu[::step], signs)[0] for signs in patterns]
        keep = sorted(np.argsort(coarse, kind="stable")[:SEARCH_KEEP])
        patterns = [patterns[i] for i in keep]
    fine = [error(t_imu, imu, signs) for signs in patterns]
    i = min(range(len(patterns)), key=lambda j: fine[j][0])
    return patterns[i], fine[i][1]


def innovation_test(v_dvl, ok, dv, turned, covered, dt_s, cfg) -> tuple[np.ndarray, np.ndarray]:
    """Return the flagged epochs (N,) and each tested epoch's statistic d^T S^-1 d (N,; NaN where untested) of the
    filter and runs of the module docstring, over interval_sums' dv, turned and covered."""
    from scipy.special import chdtri  # scipy.special, not scipy.stats: a fraction of the import time

    limit, R = chdtri(3, cfg.bias_alpha), np.square(cfg.bias_r_mps)
    angle = np.linalg.norm(turned, axis=1)[:, None]
    q = np.square(cfg.bias_q_mps) + np.square(np.asarray(cfg.bias_turn_mps_per_rad) * angle)  # (N, 3)
    beta = np.square(cfg.bias_accel_mps2 * np.asarray(dt_s))[:, None]  # (N, 1)
    flags, stat = np.zeros(len(v_dvl), dtype=bool), np.full(len(v_dvl), np.nan)
    x = P = step = None  # the filter; in a run, the step's [x, P, offset, S at its start, all follow it]
    m, b, run = 0, np.zeros(3), []  # m: intervals since the last update; b: the offset the DVL carries
    for k, z in enumerate(v_dvl):
        if x is not None and not covered[k]:
            flags[run], x, step, run = b.any(), None, None, []  # no IMU to carry it over: start again
        if x is not None:
            m += 1
            x, P = propagate(x, dv[k], turned[k]), P + q[k] + (2 * m - 1) * beta[k]
        if step is not None:
            step[0], step[1] = propagate(step[0], dv[k], turned[k]), step[1] + q[k] + beta[k]
        if not ok[k]:
            continue
        if x is None:
            x, P, m, b, run = z.copy(), R.copy(), 0, np.zeros(3), []
            continue
        S = P + R
        d = z - b - x
        stat[k] = float(np.sum(d**2 / S))
        flags[k] = b.any()
        if step is None and stat[k] > limit:  # the DVL stepped by d, or the prediction erred
            step, run, flags[k] = [x.copy(), P * R / S, b + d, S, True], [k], True
            continue
        if step is not None:
            d_step = z - step[2] - step[0]
            stat_step = float(np.sum(d_step**2 / (step[1] + R)))
            if stat[k] <= limit and stat[k] <= stat_step:  # the vectors came back: a transient
                flags[run], step, run = b.any(), None, []
            else:
                if stat_step <= limit:  # the vector follows the step
                    gain = step[1] / (step[1] + R)
                    step[0], step[1] = step[0] + gain * d_step, (1 - gain) * step[1]
                step[4] &= stat_step <= limit
                run.append(k)
                flags[k] = True
                if len(run) == cfg.bias_confirm:
                    if step[4]:  # a step bias: its offset is carried from here on
                        (x, P, b, S_start, _), m = step, 0
                        if np.sum(b**2 / S_start) <= limit:
                            b = np.zeros(3)  # a step back to no offset: the bias is gone
                        flags[run] = b.any()
                    else:  # the DVL left the IMU (a drift, a burst, a manoeuvre it lost): flagged, restarted
                        x, P, m = z - b, R.copy(), 0
                    step, run = None, []
                continue
        gain = P / S
        x, P, m = x + gain * d, (1 - gain) * P, 0
    flags[run] = b.any()  # a run still judged when the mission ends
    return flags, stat
