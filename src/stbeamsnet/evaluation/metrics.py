"""Forecast metrics of the paper, computed on the speed (norm of the velocity vector)."""

import numpy as np


def _speeds(v_true: np.ndarray, v_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Returns the true and predicted speeds (N,) of two (N, 3) velocity arrays."""
    v_true = np.asarray(v_true, dtype=np.float64)
    v_pred = np.asarray(v_pred, dtype=np.float64)
    if v_true.ndim != 2 or v_true.shape[1] != 3 or v_true.shape != v_pred.shape:
        raise ValueError(f"v_true and v_pred must both be (N, 3), got {v_true.shape} and {v_pred.shape}")
    if len(v_true) == 0:
        raise ValueError("no samples: v_true and v_pred are empty")
    return np.linalg.norm(v_true, axis=1), np.linalg.norm(v_pred, axis=1)


def speed_errors(v_true: np.ndarray, v_pred: np.ndarray) -> np.ndarray:
    """Returns the signed speed errors |v_pred| - |v_true| (N,) [m/s]."""
    s, s_hat = _speeds(v_true, v_pred)
    return s_hat - s


def speed_metrics(v_true: np.ndarray, v_pred: np.ndarray) -> dict:
    """Returns RMSE, MAE [m/s] and [% of mean true speed], R^2, VAF [%] and per-axis RMSE.

    Undefined ratios (a constant true speed, or a zero mean speed) are NaN.
    """
    s, s_hat = _speeds(v_true, v_pred)
    e = s - s_hat
    rmse = float(np.sqrt(np.mean(e**2)))
    mae = float(np.mean(np.abs(e)))
    mean_speed = float(np.mean(s))
    ss_tot = float(np.sum((s - mean_speed) ** 2))
    var_s = float(np.var(s))

    def ratio(a: float, b: float) -> float:
        return a / b if b > 0 else float("nan")

    axis_rmse = np.sqrt(np.mean((np.asarray(v_true, float) - np.asarray(v_pred, float)) ** 2, axis=0))
    return {
        "rmse": rmse,
        "mae": mae,
        "rmse_pct": 100 * ratio(rmse, mean_speed),
        "mae_pct": 100 * ratio(mae, mean_speed),
        "r2": 1 - ratio(float(np.sum(e**2)), ss_tot),
        "vaf": 100 * (1 - ratio(float(np.var(e)), var_s)),
        "vec_rmse": {axis: float(r) for axis, r in zip("xyz", axis_rmse)},
    }
