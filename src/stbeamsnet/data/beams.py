"""DVL beam geometry and the unit-under-test noise model, applied per beam.

The paper makes a unit under test from the real DVL by adding a scale factor, a bias and white
noise, then solving the least-squares body velocity. The public BeamsNet code applies the noise
per beam, y = (1 + s) H v + b + n; we follow it, with the paper's sigma (0.042 m/s, not 0.042^2).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from stbeamsnet.errors import ConfigError


@dataclass(frozen=True)
class NoiseConfig:
    theta_deg: float = 20.0  # beam tilt from the vertical ("x" configuration)
    scale_factor: float = 0.007  # s, 0.7 % of each beam velocity
    bias_mps: float = 0.0001  # b, added to each beam
    std_mps: float = 0.042  # sigma of the zero-mean white Gaussian noise on each beam


def beam_matrix(theta_deg: float) -> np.ndarray:
    """Return H (4, 3): row i is beam i's unit direction, psi_i = (i - 1) pi/2 + pi/4."""
    theta = np.deg2rad(theta_deg)
    psi = np.arange(4) * np.pi / 2 + np.pi / 4
    return np.stack([np.cos(psi) * np.sin(theta), np.sin(psi) * np.sin(theta), np.full(4, np.cos(theta))], axis=1)


def beam_velocities(v_body: np.ndarray, theta_deg: float) -> np.ndarray:
    """Return the four beam velocities (N, 4) of body velocities (N, 3): H v."""
    return v_body @ beam_matrix(theta_deg).T


def least_squares_velocity(y: np.ndarray, theta_deg: float) -> np.ndarray:
    """Return the body velocity (N, 3) from beam velocities (N, 4): (H^T H)^-1 H^T y."""
    H = beam_matrix(theta_deg)
    return np.linalg.solve(H.T @ H, H.T @ y.T).T


def unit_under_test(v_body: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """Return the body velocity (N, 3) a noisy DVL would report for the true `v_body` (N, 3)."""
    if noise.std_mps < 0:
        raise ConfigError(f"dataset.noise.std_mps must be >= 0, got {noise.std_mps}")
    y = (1.0 + noise.scale_factor) * beam_velocities(v_body, noise.theta_deg) + noise.bias_mps
    y = y + rng.normal(0.0, noise.std_mps, size=y.shape)
    return least_squares_velocity(y, noise.theta_deg)


def redraw_past(dvl_past_clean: np.ndarray, noise: NoiseConfig, rng: np.random.Generator) -> np.ndarray:
    """Return fresh measured past vectors (N, n, 3): the clean ones through the unit under test again."""
    clean = np.asarray(dvl_past_clean, dtype=np.float64)
    return unit_under_test(clean.reshape(-1, 3), noise, rng).reshape(clean.shape).astype(np.float32)
