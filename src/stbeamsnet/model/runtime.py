"""ONNX Runtime forecast of an exported model.onnx: numpy arrays in, m/s out, the TorchScript file's errors.

Imports numpy and onnxruntime only (no torch), as an onboard computer or a serving process would. The
ONNX graph cannot raise (model/export.py), so `OnnxForecast` checks the shapes and turns flag 4 (past
DVL vectors with NaN or inf) into the very errors model.ts raises: one behaviour for both files.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

META = "meta.json"  # the metadata property export_onnx writes (model/export.py: META)
NO_FORECAST = 4  # the flag of a row whose past DVL vectors are not finite (export.ONNX_FLAGS)
LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}
# No level has an accuracy cost in benchmarks/export_latency.py, and the three optimising ones are within 2 % of
# each other on the configured model (0.85 to 0.87 ms, docs/outages.md); "extended" and "all" fuse the residual
# additions into the layer norms (SkipLayerNormalization), slower at batch 1 for the Table 1 model when measured.
# The least rewriting of the graph for the same speed:
DEFAULT_LEVEL = "basic"


def session(path: Path | str, threads: int = 1, level: str = DEFAULT_LEVEL) -> ort.InferenceSession:
    """Return an ONNX Runtime CPU session of `path` on `threads` threads at graph optimisation `level` (LEVELS)."""
    options = ort.SessionOptions()
    options.intra_op_num_threads = threads
    options.inter_op_num_threads = 1
    options.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    options.graph_optimization_level = LEVELS[level]
    return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])


class OnnxForecast:
    """An exported model.onnx behind the checks model.ts makes: `forecast_flagged`, `flags`, and a call."""

    def __init__(self, path: Path | str, threads: int = 1, level: str = DEFAULT_LEVEL):
        self.session = session(path, threads, level)
        self.meta = json.loads(self.session.get_modelmeta().custom_metadata_map[META])
        self.imu_len = self.meta["inputs"]["imu"]["shape"][1]
        self.dvl_len = self.meta["inputs"]["dvl"]["shape"][1]
        self.imu_channels = self.meta["inputs"]["imu"]["shape"][2]
        self.imu_layout = ", ".join(self.meta["inputs"]["imu"]["channels"])

    def __call__(self, imu: np.ndarray, dvl: np.ndarray) -> np.ndarray:
        """Return the velocity (B, 3) [m/s]: the network's, or MA where a row's flag is not 0."""
        return self.forecast_flagged(imu, dvl)[0]

    def forecast_flagged(self, imu: np.ndarray, dvl: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Return the velocity (B, 3) [m/s] and each row's flag (B,); raise ValueError on what MA cannot answer."""
        imu = np.ascontiguousarray(imu, dtype=np.float32)
        dvl = np.ascontiguousarray(dvl, dtype=np.float32)
        if imu.ndim != 3 or imu.shape[1] != self.imu_len or imu.shape[2] != self.imu_channels:
            raise ValueError(
                f"imu must be (B, {self.imu_len}, {self.imu_channels}): {self.imu_layout}; got {list(imu.shape)}"
            )
        if dvl.ndim != 3 or dvl.shape[1] != self.dvl_len or dvl.shape[2] != 3:
            raise ValueError(f"dvl must be (B, {self.dvl_len}, 3): the past DVL vectors; got {list(dvl.shape)}")
        if imu.shape[0] != dvl.shape[0]:
            raise ValueError(f"imu holds {imu.shape[0]} rows and dvl {dvl.shape[0]}")
        velocity, flag = self.session.run(None, {"imu": imu, "dvl": dvl})
        if (flag == NO_FORECAST).any():
            raise ValueError("dvl holds NaN or inf: give the last valid vectors (or forecasts), not invalid epochs")
        return velocity, flag

    def sigma(self, dvl: np.ndarray, flag: np.ndarray, step: int = 0) -> np.ndarray:
        """Return the standard deviation (B, 3) [m/s] of the forecasts at outage step `step` (0: the first missing
        epoch): the network's calibrated one (meta.json's uncertainty, from the validation missions), MA's where
        the flag is not 0; raise ValueError for a file without it."""
        spread = self.meta.get("uncertainty")
        if spread is None:
            raise ValueError("the file carries no calibrated standard deviation: export it again (dvc repro train)")
        network = np.asarray(spread["sigma_mps"], np.float64)
        ma_scale = np.asarray(spread["ma_scale"], np.float64)
        j = min(step, len(network) - 1)
        dvl = np.asarray(dvl, np.float64)
        ma = np.sqrt((np.asarray(spread["dvl_variance"]) + dvl.var(axis=1)) / dvl.shape[1] * ma_scale[j])
        return np.where(np.asarray(flag)[:, None] == 0, network[j], ma).astype(np.float32)

    def mission_ratio(self, residuals: np.ndarray, ma: bool = False) -> np.ndarray:
        """Return rho (3,), the mission's own variance ratio that `sigma` is to be multiplied by the root of
        (evaluation/adaptive.py), from the network's (MA's with `ma`) one-step residuals so far (N, 3): its
        forecast minus the DVL vector then measured, at every epoch the DVL measured before the outage. 1 for a
        file without the ratio's constants, or before any residual."""
        spread = self.meta.get("uncertainty", {})
        if "prior_epochs" not in spread:
            return np.ones(3)
        c = np.asarray(spread["ma_residual_variance" if ma else "residual_variance"], np.float64)
        r2 = np.asarray(residuals, np.float64).reshape(-1, 3) ** 2 / c
        nu0 = float(spread["prior_epochs"])
        return (nu0 + r2.sum(axis=0)) / (nu0 + len(r2))

    def dof(self, flag: np.ndarray, step: int = 0) -> np.ndarray:
        """Return the degrees of freedom (B, 3) of the forecasts' Student-t at outage step `step`: the network's
        (meta.json's uncertainty), MA's where the flag is not 0; with `sigma`, the central interval of level p is
        velocity +- sigma t_dof((1 + p) / 2). Raise ValueError for a file without them."""
        spread = self.meta.get("uncertainty", {})
        if "dof" not in spread:
            raise ValueError("the file carries no degrees of freedom: export it again (dvc repro train)")
        network, ma = np.asarray(spread["dof"], np.float64), np.asarray(spread["ma_dof"], np.float64)
        j = min(step, len(network) - 1)
        return np.where(np.asarray(flag)[:, None] == 0, network[j], ma[j]).astype(np.float32)

    def flags(self, imu: np.ndarray, dvl: np.ndarray) -> np.ndarray:
        """Return each row's flag (B,): 0 the network answers, else why MA does; raise on what MA cannot answer."""
        return self.forecast_flagged(imu, dvl)[1]
