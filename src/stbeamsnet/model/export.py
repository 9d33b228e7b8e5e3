"""Onboard export: a trained fold's forecast as one TorchScript file and one ONNX file, normalisation baked in.

The file takes raw arrays, as the vehicle has them: the IMU window since the last DVL epoch (B, L, C:
acc x, y, z [m/s^2], gyro x, y, z [rad/s] and, for a model.levelled model, the levelling filter's
acceleration x, y, z [m/s^2] (data/levelling.py, which the vehicle runs on its IMU stream); oldest first,
resampled to L samples; meta.json names the channels) and the n previous
DVL vectors (B, n, 3) [m/s], oldest first; it returns the body-frame velocity (B, 3) [m/s]. It loads
with `torch.jit.load` alone (examples/onboard_forecast.py); `meta.json` inside it says the layout.

The file checks its inputs and never answers NaN (`Guarded`). A window of the wrong shape, or past DVL
vectors that are NaN or inf, raise an error: nothing, not even the moving average, can be forecast from
them, and a wrong shape is the caller's bug. A row whose IMU window holds NaN or inf, or whose IMU or DVL
values lie far outside the training ranges (beyond them by more than `range_margin` of their span),
gets the moving average (MA) of its past vectors instead of the network's extrapolation, and a flag
saying why: an outage must still get an answer, and MA is the pipeline's baseline. `forward` returns
the velocity alone; `forecast_flagged` returns (velocity, flag), `flags` the flags (meta.json: FLAGS).

The ONNX file (`export_onnx`, run by ONNX Runtime: model/runtime.py) computes the same rows and flags in
its graph, but an ONNX graph cannot raise: a wrong shape is refused by ONNX Runtime itself (the batch
size alone is free), and a row whose past DVL vectors are NaN or inf gets flag 4 and a NaN velocity.
`runtime.OnnxForecast` turns both into the TorchScript file's errors, word for word.
"""

from __future__ import annotations

import io
import json
import logging
import warnings
from pathlib import Path

import numpy as np
import torch

from stbeamsnet.io import atomic_file
from stbeamsnet.model.network import raw_channels
from stbeamsnet.model.training import ForecastModule

META = "meta.json"
FLAGS = {
    0: "network",
    1: "imu not finite: MA",
    2: "imu far outside the training range: MA",
    3: "dvl far outside the training range: MA",
}
# The ONNX graph's extra flag, for what the TorchScript file raises on (module docstring).
ONNX_FLAGS = {**FLAGS, 4: "dvl not finite: no forecast (NaN); runtime.OnnxForecast raises"}
OPSET = 20  # the opset the dynamo exporter wrote before
RANGE_MARGIN = 0.5  # "far outside": beyond the training range by more than this fraction of its span
IMU_CHANNELS = ["acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z", "level_x", "level_y", "level_z"]
IMU_UNITS = ["m/s^2"] * 3 + ["rad/s"] * 3 + ["m/s^2"] * 3


class Forecast(torch.nn.Module):
    """A ForecastModule's network, normalisation buffers and forward as a plain module.

    A LightningModule does not trace (its trainer property raises outside a Trainer); borrowing the
    very methods keeps one definition of the forecast.
    """

    def __init__(self, module: ForecastModule):
        super().__init__()
        self.net = module.net
        for name, value in module.named_buffers(recurse=False):
            self.register_buffer(name, value.detach().clone())
        self.hparams, self.cfg = module.hparams, module.cfg

    _inputs = ForecastModule._inputs
    _reference = ForecastModule._reference
    _scaled = ForecastModule._scaled
    forward = ForecastModule.forward


def input_ranges(imu: np.ndarray, dvl_past: np.ndarray) -> dict[str, list[float]]:
    """Return per-channel min and max of training IMU windows (N, L, C) and past DVL vectors (N, n, 3)."""
    return {
        "imu_min": imu.min(axis=(0, 1)).astype(float).tolist(),
        "imu_max": imu.max(axis=(0, 1)).astype(float).tolist(),
        "dvl_min": dvl_past.min(axis=(0, 1)).astype(float).tolist(),
        "dvl_max": dvl_past.max(axis=(0, 1)).astype(float).tolist(),
    }


def _bounds(ranges: dict | None, key: str, channels: int, margin: float) -> tuple[torch.Tensor, torch.Tensor]:
    if ranges is None:  # no training ranges given: only shapes and finiteness are checked
        return torch.full((channels,), -torch.inf), torch.full((channels,), torch.inf)
    # The dataset may hold more IMU channels than the model takes (a model without the levelled ones).
    lo, hi = torch.tensor(ranges[f"{key}_min"][:channels]), torch.tensor(ranges[f"{key}_max"][:channels])
    return lo - margin * (hi - lo), hi + margin * (hi - lo)


class Guarded(torch.nn.Module):
    """The exported forecast behind its input checks (module docstring); scripted, as tracing drops control flow."""

    def __init__(self, forecast, imu_len: int, imu_channels: int, dvl_len: int, ranges: dict | None, margin: float):
        super().__init__()
        self.forecast = forecast
        self.imu_len, self.imu_channels, self.dvl_len = imu_len, imu_channels, dvl_len
        self.imu_layout = ", ".join(IMU_CHANNELS[:imu_channels])
        for key, channels in (("imu", imu_channels), ("dvl", 3)):
            lo, hi = _bounds(ranges, key, channels, margin)
            self.register_buffer(f"{key}_lo", lo.float())
            self.register_buffer(f"{key}_hi", hi.float())

    def forward(self, imu: torch.Tensor, dvl: torch.Tensor) -> torch.Tensor:
        """Return the velocity (B, 3) [m/s]: the network's, or MA where a row's flag is not 0."""
        return self.forecast_flagged(imu, dvl)[0]

    @torch.jit.export
    def forecast_flagged(self, imu: torch.Tensor, dvl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the velocity (B, 3) [m/s] and each row's flag (B,) (FLAGS)."""
        imu, dvl = imu.to(torch.float32), dvl.to(torch.float32)
        flag = self.flags(imu, dvl)
        ok = flag == 0
        v = self.forecast(torch.where(ok.view(-1, 1, 1), imu, torch.zeros_like(imu)), dvl)  # (B, 3)
        return torch.where(ok.view(-1, 1), v, dvl.mean(dim=1)), flag

    @torch.jit.export
    def flags(self, imu: torch.Tensor, dvl: torch.Tensor) -> torch.Tensor:
        """Return each row's flag (B,): 0 the network answers, else why MA does; raise on what MA cannot answer."""
        if imu.dim() != 3 or imu.size(1) != self.imu_len or imu.size(2) != self.imu_channels:
            raise ValueError(
                f"imu must be (B, {self.imu_len}, {self.imu_channels}): {self.imu_layout}; got {list(imu.shape)}"
            )
        if dvl.dim() != 3 or dvl.size(1) != self.dvl_len or dvl.size(2) != 3:
            raise ValueError(f"dvl must be (B, {self.dvl_len}, 3): the past DVL vectors; got {list(dvl.shape)}")
        if imu.size(0) != dvl.size(0):
            raise ValueError(f"imu holds {imu.size(0)} rows and dvl {dvl.size(0)}")
        if not bool(torch.isfinite(dvl).all()):
            raise ValueError("dvl holds NaN or inf: give the last valid vectors (or forecasts), not invalid epochs")
        return self.row_flags(imu, dvl)

    def row_flags(self, imu: torch.Tensor, dvl: torch.Tensor) -> torch.Tensor:
        """Return each row's flag (B,) 0..3 (FLAGS), whatever the shapes and the DVL values."""
        flag = torch.zeros(imu.size(0), dtype=torch.int64)
        flag = torch.where(((dvl < self.dvl_lo) | (dvl > self.dvl_hi)).flatten(1).any(dim=1), 3, flag)
        flag = torch.where(((imu < self.imu_lo) | (imu > self.imu_hi)).flatten(1).any(dim=1), 2, flag)
        return torch.where(~torch.isfinite(imu).flatten(1).all(dim=1), 1, flag)


class OnnxGuarded(Guarded):
    """The input checks as graph operations, for ONNX: no raise, flag 4 and NaN for non-finite past DVL."""

    def forward(self, imu: torch.Tensor, dvl: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Return the velocity (B, 3) [m/s] and each row's flag (B,) (ONNX_FLAGS)."""
        dvl_ok = torch.isfinite(dvl).flatten(1).all(dim=1)  # (B,)
        flag = torch.where(dvl_ok, self.row_flags(imu, dvl), 4)
        ok = flag == 0
        # Rows the network does not answer get zeros, so that no NaN enters a matmul.
        v = self.forecast(torch.where(ok.view(-1, 1, 1), imu, 0.0), torch.where(dvl_ok.view(-1, 1, 1), dvl, 0.0))
        v = torch.where(ok.view(-1, 1), v, dvl.mean(dim=1))  # (B, 3)
        return torch.where(dvl_ok.view(-1, 1), v, torch.nan), flag


def metadata(
    module, extra: dict | None = None, ranges: dict | None = None, margin: float = RANGE_MARGIN, flags: dict = FLAGS
) -> dict:
    """Return what a user of the exported file needs to know: input shapes, units, channel order, model."""
    hp = module.hparams
    return {
        "inputs": {
            "imu": {
                "shape": ["B", hp.imu_len, raw_channels(module.cfg)],
                "channels": IMU_CHANNELS[: raw_channels(module.cfg)],
                "units": IMU_UNITS[: raw_channels(module.cfg)],
                "meaning": "IMU samples of the intervals up to the missing DVL epoch, oldest first, "
                f"resampled by timestamp to {hp.imu_len} samples; level_*: the levelling filter's acceleration "
                "(specific force plus its gravity estimate, in the DVL's axes: stbeamsnet.data.levelling)",
            },
            "dvl": {
                "shape": ["B", hp.dvl_len, 3],
                "channels": ["x", "y", "z"],
                "units": ["m/s"] * 3,
                "meaning": f"the {hp.dvl_len} previous DVL body velocities (measured, or forecast during "
                "an outage), oldest first",
            },
        },
        "output": {"shape": ["B", 3], "units": "m/s", "meaning": "body-frame velocity at the missing DVL epoch"},
        "model": dict(hp.model),
        "target": hp.target,
        "dtype": "float32",
        "guard": {
            "flags": {str(k): v for k, v in flags.items()},
            "errors": "a wrong shape, or past DVL vectors with NaN or inf",
            "training_ranges": ranges,
            "range_margin": margin if ranges is not None else None,
        },
        **(extra or {}),
    }


@torch.no_grad()
def export_torchscript(
    module, path: Path, extra: dict | None = None, ranges: dict | None = None, margin: float = RANGE_MARGIN
) -> Path:
    """Return `path` after writing the module's forecast there as a TorchScript file: the traced, frozen
    network behind the scripted input checks; `ranges` (input_ranges of the training samples) enable the
    range check."""
    module = module.cpu().eval()
    hp = module.hparams
    # Traced on a batch of 2: shapes are read at run time, so any batch size works (tests check 1 and more).
    example = (torch.zeros(2, hp.imu_len, raw_channels(module.cfg)), torch.zeros(2, hp.dvl_len, 3))
    with warnings.catch_warnings():
        # The patch embedding's padding depends on the window length alone, fixed for the file.
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        traced = torch.jit.trace(Forecast(module).eval(), example, check_trace=False)
    guarded = torch.jit.script(Guarded(traced, hp.imu_len, raw_channels(module.cfg), hp.dvl_len, ranges, margin).eval())
    guarded = torch.jit.freeze(guarded, preserved_attrs=["forecast_flagged", "flags"])
    with atomic_file(Path(path), "wb") as f:
        torch.jit.save(guarded, f, _extra_files={META: json.dumps(metadata(module, extra, ranges, margin), indent=2)})
    return Path(path)


@torch.no_grad()
def export_onnx(
    module, path: Path, extra: dict | None = None, ranges: dict | None = None, margin: float = RANGE_MARGIN
) -> Path:
    """Return `path` after writing the module's forecast there as an ONNX file: inputs `imu` (B, L, C) and `dvl`
    (B, n, 3) float32, outputs `velocity` (B, 3) and `flag` (B,) int64, the metadata as the `meta.json` property."""
    module = module.cpu().eval()
    hp = module.hparams
    channels = raw_channels(module.cfg)
    guarded = OnnxGuarded(Forecast(module), hp.imu_len, channels, hp.dvl_len, ranges, margin).eval()
    example = (torch.zeros(2, hp.imu_len, channels), torch.zeros(2, hp.dvl_len, 3))
    buffer = io.BytesIO()
    quiet = [logging.getLogger(name) for name in ("torch.onnx", "torch.export", "torch._export")]
    levels = [log.level for log in quiet]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # the exporter's notes on axis names, tracing and its deprecation
        for log in quiet:
            log.setLevel(logging.ERROR)
        try:
            # The TorchScript-based exporter: 1 to 2 s against the dynamo exporter's 9 to 15 s for the same graph,
            # paid by the first seed of every fold (README, "Results of the default run").
            torch.onnx.export(
                guarded,
                example,
                buffer,
                input_names=["imu", "dvl"],
                output_names=["velocity", "flag"],
                dynamic_axes={"imu": {0: "B"}, "dvl": {0: "B"}, "velocity": {0: "B"}, "flag": {0: "B"}},
                opset_version=OPSET,
                dynamo=False,
            )
        finally:
            for log, level in zip(quiet, levels):
                log.setLevel(level)
    import onnx  # here, not at the top: the entries that export nothing skip its import

    proto = onnx.load_from_string(buffer.getvalue())
    meta = metadata(module, {**(extra or {}), "format": "onnx"}, ranges, margin, flags=ONNX_FLAGS)
    meta["guard"]["errors"] = "none raised in the graph: ONNX Runtime refuses a wrong shape; flag 4 is no forecast"
    entry = proto.metadata_props.add()
    entry.key, entry.value = META, json.dumps(meta, indent=2)
    with atomic_file(Path(path), "wb") as f:
        f.write(proto.SerializeToString())
    return Path(path)


def load_exported(path: Path) -> tuple[torch.jit.ScriptModule, dict]:
    """Return the exported module and its metadata."""
    extra = {META: ""}
    module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    return module.eval(), json.loads(extra[META])
