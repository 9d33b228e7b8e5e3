"""Onboard export: a trained fold's forecast as one TorchScript file, normalisation baked in.

The file takes raw arrays, as the vehicle has them: the IMU window since the last DVL epoch (B, L, 6:
acc x, y, z [m/s^2], gyro x, y, z [rad/s], oldest first, resampled to L samples) and the n previous
DVL vectors (B, n, 3) [m/s], oldest first; it returns the body-frame velocity (B, 3) [m/s]. It loads
with `torch.jit.load` alone (examples/onboard_forecast.py); `meta.json` inside it says the layout.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import torch

from stbeamsnet.io import atomic_file
from stbeamsnet.model.training import ForecastModule

META = "meta.json"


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
        self.hparams = module.hparams

    _inputs = ForecastModule._inputs
    forward = ForecastModule.forward


def metadata(module, extra: dict | None = None) -> dict:
    """Return what a user of the exported file needs to know: input shapes, units, channel order, model."""
    hp = module.hparams
    return {
        "inputs": {
            "imu": {
                "shape": ["B", hp.imu_len, 6],
                "channels": ["acc_x", "acc_y", "acc_z", "gyro_x", "gyro_y", "gyro_z"],
                "units": ["m/s^2"] * 3 + ["rad/s"] * 3,
                "meaning": "IMU samples of the interval since the last DVL epoch, oldest first, "
                f"resampled by timestamp to {hp.imu_len} samples",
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
        **(extra or {}),
    }


@torch.no_grad()
def export_torchscript(module, path: Path, extra: dict | None = None) -> Path:
    """Return `path` after writing the module's forecast there as a traced, frozen TorchScript file."""
    module = module.cpu().eval()
    hp = module.hparams
    # Traced on a batch of 2: shapes are read at run time, so any batch size works (tests check 1 and more).
    example = (torch.zeros(2, hp.imu_len, 6), torch.zeros(2, hp.dvl_len, 3))
    with warnings.catch_warnings():
        # The patch embedding's padding depends on the window length alone, fixed for the file.
        warnings.filterwarnings("ignore", category=torch.jit.TracerWarning)
        traced = torch.jit.freeze(torch.jit.trace(Forecast(module).eval(), example, check_trace=False))
    with atomic_file(Path(path), "wb") as f:
        torch.jit.save(traced, f, _extra_files={META: json.dumps(metadata(module, extra), indent=2)})
    return Path(path)


def load_exported(path: Path) -> tuple[torch.jit.ScriptModule, dict]:
    """Return the exported module and its metadata."""
    extra = {META: ""}
    module = torch.jit.load(str(path), map_location="cpu", _extra_files=extra)
    return module.eval(), json.loads(extra[META])
