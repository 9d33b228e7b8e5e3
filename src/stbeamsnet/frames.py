"""Navigation frames and the Earth model: body-to-NED rotation, normal gravity, radii of curvature.

Shared by the simulator (which makes the IMU from the motion) and the horizon evaluation (which rotates
body-frame velocity errors into the navigation frame with the GT attitude).
"""

from __future__ import annotations

import math

import numpy as np

EARTH_RATE_RPS = 7.292115e-5
WGS84_A_M = 6378137.0
WGS84_E2 = 6.69437999014e-3


def rotation_nb(roll: np.ndarray, pitch: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Return R (m, 3, 3) taking body vectors to NED (yaw-pitch-roll order)."""
    sf, cf, st, ct, sp, cp = np.sin(roll), np.cos(roll), np.sin(pitch), np.cos(pitch), np.sin(yaw), np.cos(yaw)
    return np.stack(
        [
            np.stack([cp * ct, cp * st * sf - sp * cf, cp * st * cf + sp * sf], -1),
            np.stack([sp * ct, sp * st * sf + cp * cf, sp * st * cf - cp * sf], -1),
            np.stack([-st, ct * sf, ct * cf], -1),
        ],
        -2,
    )


def gravity_mps2(lat_rad: float) -> float:
    """Return the normal gravity at sea level at a latitude (Somigliana)."""
    s2 = math.sin(lat_rad) ** 2
    return 9.7803253359 * (1 + 0.00193185265241 * s2) / math.sqrt(1 - WGS84_E2 * s2)


def earth_radii_m(lat_rad: float) -> tuple[float, float]:
    """Return the meridian and prime-vertical radii of curvature (R_M, R_N) at a latitude."""
    d = 1 - WGS84_E2 * math.sin(lat_rad) ** 2
    return WGS84_A_M * (1 - WGS84_E2) / d**1.5, WGS84_A_M / math.sqrt(d)
