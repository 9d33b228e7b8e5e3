"""Forecast an AUV's body velocity through a complete DVL outage with an exported ST-BeamsNet, torch alone.

    python examples/onboard_forecast.py models/Trajectory1/seed42/model.ts                            # a steady cruise
    python examples/onboard_forecast.py models/Trajectory1/seed42/model.ts data/dataset/samples.npz   # logged data

The file (written by the train stage) holds the network with its normalisation: raw IMU and DVL
arrays in, m/s out. It loads with torch.jit.load, no project code; its meta.json gives the input
layout. Through an outage the IMU keeps arriving each second and the DVL does not: each forecast
takes that second's IMU window and the n last vectors, its own forecasts once the measured ones
run out. With a samples.npz (the dataset stage's), the outage is the first `--seconds` epochs of a
mission, and each forecast is printed beside the clean DVL vector.

The file checks its inputs and never answers NaN: a window of the wrong shape or past DVL vectors with
NaN or inf raise an error (printed here as one line, exit status 1); an IMU window with NaN or inf, or
IMU or DVL values far outside the training ranges, get the moving average of the past vectors instead
of the network, with a flag saying why (the `flag` column; meta.json's guard.flags).
"""

import argparse
import json

import numpy as np
import torch


def load(path: str) -> tuple[torch.jit.ScriptModule, dict]:
    """Return the exported forecast and its metadata."""
    extra = {"meta.json": ""}
    model = torch.jit.load(path, map_location="cpu", _extra_files=extra)
    return model.eval(), json.loads(extra["meta.json"])


@torch.inference_mode()
def forecast(model, imu: np.ndarray, dvl_past: np.ndarray) -> tuple[np.ndarray, int]:
    """Return the body velocity (3,) [m/s] and its flag (0: the network; else why it is the moving average)
    from an IMU window (L, C: meta.json names the channels) and the n past DVL vectors (n, 3), oldest first."""
    imu = torch.as_tensor(imu, dtype=torch.float32)[None]  # (1, L, C)
    dvl = torch.as_tensor(dvl_past, dtype=torch.float32)[None]  # (1, n, 3)
    if not hasattr(model, "forecast_flagged"):  # a file exported before the input checks
        return model(imu, dvl)[0].numpy().astype(np.float64), 0
    v, flag = model.forecast_flagged(imu, dvl)
    return v[0].numpy().astype(np.float64), int(flag[0])


def through_outage(model, imu_windows: np.ndarray, dvl_before: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Return the forecasts (H, 3) of an outage of H epochs and their flags: IMU windows (H, L, C), the n vectors
    before it (n, 3)."""
    history, out, flags = np.array(dvl_before, dtype=np.float64), [], []
    for imu in imu_windows:
        v, flag = forecast(model, imu, history)
        history = np.vstack([history[1:], v])  # the forecast becomes the newest past vector
        out.append(v)
        flags.append(flag)
    return np.array(out), flags


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", help="an exported model.ts")
    parser.add_argument("samples", nargs="?", help="a samples.npz of the dataset stage (optional)")
    parser.add_argument("--mission", help="the mission of samples.npz (default: its first)")
    parser.add_argument("--seconds", type=int, default=10, help="outage length [DVL epochs]")
    args = parser.parse_args()
    model, meta = load(args.model)
    names = meta.get("guard", {}).get("flags", {"0": "network"})
    _, L, channels = meta["inputs"]["imu"]["shape"]
    _, n, _ = meta["inputs"]["dvl"]["shape"]
    if args.samples is None:
        # Level, straight and steady at 1.5 m/s: the accelerometers read the reaction to gravity (z down), no rotation
        # and, for a levelled model, no acceleration once gravity is taken off.
        imu = np.zeros((args.seconds, L, channels))
        imu[:, :, 2] = -9.81
        truth = None
        start = np.tile([1.5, 0.0, 0.05], (n, 1))
    else:
        with np.load(args.samples) as f:
            mission = f["mission"]
            rows = np.flatnonzero(mission == (args.mission or mission[0]))[: args.seconds]
            # The dataset holds the IMU of several DVL intervals; the model sees the newest L samples.
            imu, dvl_past, truth = f["imu"][rows][:, -L:, :channels], f["dvl_past"][rows], f["target"][rows]
        start = dvl_past[0]
    try:
        forecasts, flags = through_outage(model, imu, start)
    except torch.jit.Error as err:  # the file refused its input: its message's last line says why
        raise SystemExit(f"error: {str(err).strip().splitlines()[-1]}") from None
    header = f"{'t [s]':>5} {'vx':>8} {'vy':>8} {'vz':>8} {'speed':>7}"
    print(header + ("  true speed  error" if truth is not None else "") + "  flag")
    for k, f in enumerate(forecasts):
        line = f"{k + 1:5d} {f[0]:8.3f} {f[1]:8.3f} {f[2]:8.3f} {np.linalg.norm(f):7.3f}"
        if truth is not None:
            s = np.linalg.norm(truth[k])
            line += f"  {s:10.3f} {np.linalg.norm(f) - s:+6.3f}"
        print(line + f"  {flags[k]} {names.get(str(flags[k]), '')}")


if __name__ == "__main__":
    main()
