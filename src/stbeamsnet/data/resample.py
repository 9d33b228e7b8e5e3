"""An IMU log at any rate, brought to the model's rate (`ingest.imu_rate_hz`) with an anti-aliased resampler.

The network sees a fixed number of IMU samples per DVL interval, so a 50, 200 or 400 Hz IMU is resampled
to the model's 100 Hz. Decimating by dropping samples would fold the vibration above the new Nyquist rate
into the window; scipy's polyphase resampler low-passes first (a Kaiser-windowed FIR) and is exact in
time. It wants a uniform input, and exported clocks jitter, so the log is first interpolated onto the
uniform grid of its own nominal rate (the one whose ratio to the model's is a small fraction: 200 Hz for a
log that measures 199.97 Hz). A log within `SAME_RATE` of the model's rate is left as it is, sample for sample.
"""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import numpy as np

from stbeamsnet.errors import RawLogError

SAME_RATE = 0.02  # a measured rate this close to the model's is the model's (the Snapir IMU: 99.997 Hz)
MAX_DENOMINATOR = 64  # the model's rate over the log's as p/q with q at most this: 256 Hz is 25/64 of 100 Hz


def measured_rate_hz(t: np.ndarray) -> float:
    """Return a log's rate from its timestamps: one over the median sample interval."""
    return 1.0 / float(np.median(np.diff(t)))


def imu_at_rate(
    path: Path, imu: np.ndarray, rate_hz: float, range_hz: tuple[float, float], notes: list[str] | None = None
) -> np.ndarray:
    """Return the IMU rows (N', 7) at `rate_hz`: as they are when the log's measured rate is the model's,
    resampled otherwise (with a line in `notes`); a rate outside `range_hz` raises RawLogError naming it."""
    t = imu[:, 0]
    raw_hz = measured_rate_hz(t)
    lo, hi = range_hz
    if not lo <= raw_hz <= hi:
        raise RawLogError(
            path,
            f"IMU at {raw_hz:.4g} Hz (median interval {1 / raw_hz:.4g} s) is outside the rates this model is fed "
            f"from, ingest.imu_rate_range_hz = [{lo:g}, {hi:g}] Hz",
        )
    if abs(raw_hz / rate_hz - 1) <= SAME_RATE:
        return imu
    from scipy.signal import resample_poly  # 1.3 s to import: only for a log that needs it, not every stage start

    ratio = Fraction(rate_hz / raw_hz).limit_denominator(MAX_DENOMINATOR)
    nominal_hz = rate_hz * ratio.denominator / ratio.numerator
    uniform = t[0] + np.arange(int(np.floor((t[-1] - t[0]) * nominal_hz + 1e-9)) + 1) / nominal_hz
    x = np.column_stack([np.interp(uniform, t, imu[:, c]) for c in range(1, 7)])
    # padtype="line": the filter's edges see the log's trend continued, not zeros, so the ends stay sound.
    y = resample_poly(x, ratio.numerator, ratio.denominator, axis=0, padtype="line")
    t_new = t[0] + np.arange(len(y)) / rate_hz
    keep = t_new <= t[-1] + 1e-9
    if notes is not None:
        notes.append(
            f"{path}: IMU at {raw_hz:.5g} Hz resampled to {rate_hz:g} Hz (polyphase, {ratio.numerator}/"
            f"{ratio.denominator} of its nominal {nominal_hz:g} Hz)"
        )
    return np.column_stack([t_new[keep], y[keep]])
