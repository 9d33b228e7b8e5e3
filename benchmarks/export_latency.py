"""Prints JSON: the latency of one onboard forecast (batch 1, one thread) of an exported ST-BeamsNet.

    python benchmarks/export_latency.py [models/Trajectory1/model.ts] [--calls 2000] [--threads 1]

It loads the file as an onboard computer would (torch.jit.load, examples/onboard_forecast.py) and
times forecasts of one raw IMU window and n past DVL vectors, the inputs of one missing epoch.
Without a file it exports an untrained Table 1 model of the real shapes first (untrained weights
take the same time). The median is the figure to quote: this machine's VMs stall now and then.
"""

import argparse
import json
import os
import platform
import statistics
import tempfile
import time
from pathlib import Path

import torch


def untrained_export(folder: Path) -> Path:
    """Return the path of an exported untrained Table 1 model (IMU (100, 6), DVL (3, 3))."""
    from dataclasses import asdict

    from stbeamsnet.model.export import export_torchscript
    from stbeamsnet.model.network import ModelConfig
    from stbeamsnet.model.training import ForecastModule

    stats = {
        "imu_mean": [0.0] * 6,
        "imu_std": [1.0] * 6,
        "v_mean": [0.0] * 3,
        "v_std": [1.0] * 3,
        "r_mean": [0.0] * 3,
        "r_std": [1.0] * 3,
    }
    module = ForecastModule(asdict(ModelConfig()), stats, imu_len=100, dvl_len=3)
    return export_torchscript(module, folder / "model.ts", {"fold": "untrained"})


def time_calls(f, calls: int, warmup: int) -> list[float]:
    """Return the durations [s] of `calls` calls of f after `warmup` untimed ones."""
    for _ in range(warmup):
        f()
    times = []
    for _ in range(calls):
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", help="an exported model.ts (default: an untrained Table 1 model)")
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(args.model) if args.model else untrained_export(Path(tmp))
        extra = {"meta.json": ""}
        model = torch.jit.load(str(path), map_location="cpu", _extra_files=extra).eval()
    meta = json.loads(extra["meta.json"])
    _, L, channels = meta["inputs"]["imu"]["shape"]
    _, n, _ = meta["inputs"]["dvl"]["shape"]
    g = torch.Generator().manual_seed(0)
    imu, dvl = torch.randn(1, L, channels, generator=g), torch.randn(1, n, 3, generator=g)
    with torch.inference_mode():
        times = time_calls(lambda: model(imu, dvl), args.calls, args.warmup)
    ms = sorted(t * 1e3 for t in times)
    print(
        json.dumps(
            {
                "model": str(args.model or "untrained Table 1 export"),
                "config": meta.get("model"),
                "inputs": {"imu": [1, L, channels], "dvl": [1, n, 3]},
                "threads": torch.get_num_threads(),
                "calls": len(ms),
                "median_ms": statistics.median(ms),
                "p90_ms": ms[int(0.9 * (len(ms) - 1))],
                "p99_ms": ms[int(0.99 * (len(ms) - 1))],
                "min_ms": ms[0],
                "forecasts_per_s": 1e3 / statistics.median(ms),
                "torch": torch.__version__,
                "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
                "load_avg_1min": os.getloadavg()[0],
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
