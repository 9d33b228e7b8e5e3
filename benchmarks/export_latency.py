"""Prints JSON: one onboard forecast's latency (batch 1, one thread) in each runtime, and each one's accuracy cost.

    python benchmarks/export_latency.py [models/Trajectory1/seed42] [--samples data/dataset/samples.npz]
                                        [--mission Trajectory1] [--calls 2000] [--threads 1] [--no-int8]

Runtimes: the eager module, the TorchScript file (model.ts) and the ONNX file (model.onnx) in ONNX Runtime
at each graph optimisation level, and int8 dynamic quantisation of it where the CPU has int8 dot-product
instructions (VNNI or AMX). Both files are exported anew from the fold's best.ckpt (default: an untrained
Table 1 model of the real shapes, IMU (100, 6), DVL (3, 3)), so that all runtimes hold the same weights.
Each forecast is one raw IMU window and n past DVL vectors, the inputs of one missing epoch; the calls of
the runtimes are interleaved in rounds, so a stall of this shared machine hits them all alike. The cost of
a runtime is its largest and its RMS difference from the eager forecast [m/s] over the evaluation rows
(the mission's outage epochs with --samples, else random windows), and with --samples the change of the
speed RMSE against the truth [m/s]. `onboard_path` names the fastest runtime whose largest difference is
at most 1e-5 m/s, the one to use onboard.
"""

import argparse
import json
import logging
import os
import platform
import statistics
import tempfile
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from stbeamsnet.evaluation.metrics import speed_metrics
from stbeamsnet.model.export import META, export_onnx, export_torchscript, input_ranges, load_exported
from stbeamsnet.model.network import TABLE1, raw_channels
from stbeamsnet.model.runtime import LEVELS, OnnxForecast
from stbeamsnet.model.training import ForecastModule, forecast, load_module

EXACT_MPS = 1e-5  # a runtime within this of the eager forecast costs no accuracy
STATS = {  # plausible normalisation of an untrained model: its forecasts are m/s of the right size
    "imu_mean": [0.0, 0.0, -9.8, 0.0, 0.0, 0.0],
    "imu_std": [0.5, 0.25, 0.1, 0.025, 0.01, 0.07],
    "v_mean": [2.0, 0.0, 0.0],
    "v_std": [0.4, 0.3, 0.04],
    "r_mean": [0.0, 0.0, 0.0],
    "r_std": [0.1, 0.13, 0.045],
}


def cpu_flags() -> set[str]:
    """Return the CPU's feature flags (/proc/cpuinfo), empty where it cannot be read."""
    try:
        line = next(x for x in Path("/proc/cpuinfo").read_text().splitlines() if x.startswith("flags"))
    except (OSError, StopIteration):
        return set()
    return set(line.split(":", 1)[1].split())


def the_module(model: str | None, imu_len: int) -> tuple[ForecastModule, str]:
    """Return the module of a fold's folder or checkpoint, or an untrained Table 1 model, and its description."""
    if model is None:
        torch.manual_seed(0)
        return ForecastModule(asdict(TABLE1), STATS, imu_len=imu_len, dvl_len=3), "untrained Table 1 model"
    path = Path(model)
    path = path / "best.ckpt" if path.is_dir() else path
    return load_module(path), str(path)


def evaluation_rows(module, samples: str | None, mission: str | None, rows: int) -> tuple[dict, str]:
    """Return the rows the accuracy is measured on ({"imu", "dvl_past", "target"?}) and their description."""
    hp = module.hparams
    if samples is None:
        g = np.random.default_rng(0)
        channels = raw_channels(module.cfg)
        mean = np.array(STATS["imu_mean"] + [0.0] * 3)[:channels]  # the levelled acceleration: a few cm/s^2
        std = np.array(STATS["imu_std"] + [0.05] * 3)[:channels]
        imu = mean + std * g.normal(size=(rows, hp.imu_len, channels))
        dvl = np.array(STATS["v_mean"]) + np.array(STATS["v_std"]) * g.normal(size=(rows, 1, 3))
        dvl = dvl + 0.02 * g.normal(size=(rows, hp.dvl_len, 3))
        return {"imu": imu.astype(np.float32), "dvl_past": dvl.astype(np.float32)}, f"{rows} random windows"
    with np.load(samples) as f:
        names = f["mission"]
        mission = mission or str(names[0])
        keep = (names == mission) & f["is_outage"]
        data = {k: f[k][keep] for k in ("imu", "dvl_past", "target")}
    # The newest samples, and the channels the model takes.
    data["imu"] = np.ascontiguousarray(data["imu"][:, -hp.imu_len :, : raw_channels(module.cfg)], dtype=np.float32)
    data["dvl_past"] = data["dvl_past"].astype(np.float32)
    return data, f"{samples}: {mission}, {len(data['imu'])} outage epochs"


def quantized(onnx_path: Path, folder: Path) -> Path:
    """Return an int8 dynamically quantised copy of the ONNX file (weights int8, activations quantised per call)."""
    import onnx
    from onnxruntime.quantization import QuantType, quantize_dynamic

    out, plain = folder / "model.int8.onnx", folder / "model.plain.onnx"
    model = onnx.load(str(onnx_path))
    # The exporter's recorded intermediate shapes trip the quantiser's own shape inference (768 vs 128 on the
    # head's concatenation): it infers them anew without.
    del model.graph.value_info[:]
    onnx.save(model, str(plain))
    logging.disable(logging.WARNING)  # its advice to pre-process, meant for static quantisation of CNNs
    try:
        quantize_dynamic(str(plain), str(out), weight_type=QuantType.QInt8)
    finally:
        logging.disable(logging.NOTSET)
    model, meta = onnx.load(str(out)), onnx.load(str(onnx_path)).metadata_props
    if not any(p.key == META for p in model.metadata_props):  # keep the layout OnnxForecast reads
        model.metadata_props.extend(meta)
        onnx.save(model, str(out))
    return out


def time_rounds(calls: dict, n: int, warmup: int, rounds: int = 20) -> dict[str, tuple[list[float], list[float]]]:
    """Return each callable's call durations [s], wall clock and this thread's CPU time: `n` calls each after
    `warmup`, interleaved in `rounds`. On one thread the CPU time leaves out the waits for a busy core."""
    for f in calls.values():
        for _ in range(warmup):
            f()
    times = {name: ([], []) for name in calls}
    for r in range(rounds):
        for name, f in calls.items():
            for _ in range(n // rounds + (r < n % rounds)):
                t0, c0 = time.perf_counter(), time.thread_time()
                f()
                c1, t1 = time.thread_time(), time.perf_counter()
                times[name][0].append(t1 - t0)
                times[name][1].append(c1 - c0)
    return times


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("model", nargs="?", help="a fold's model folder or best.ckpt (default: untrained Table 1)")
    parser.add_argument("--samples", help="a samples.npz: accuracy on a mission's outage epochs")
    parser.add_argument("--mission", help="the mission of --samples (default: its first)")
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--warmup", type=int, default=100)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--imu-len", type=int, default=100, help="IMU window of the untrained model")
    parser.add_argument("--rows", type=int, default=512, help="random evaluation rows without --samples")
    parser.add_argument("--no-int8", action="store_true", help="skip the int8 dynamic quantisation")
    args = parser.parse_args()
    load_at_start = os.getloadavg()[0]
    torch.set_num_threads(args.threads)
    module, described = the_module(args.model, args.imu_len)
    module = module.cpu().eval()
    data, rows = evaluation_rows(module, args.samples, args.mission, args.rows)
    flags = cpu_flags()
    int8 = sorted(flags & {"avx512_vnni", "avx_vnni", "amx_int8"})
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        ranges = input_ranges(data["imu"], data["dvl_past"])  # no row of the evaluation is flagged: all compare
        ts, _ = load_exported(export_torchscript(module, folder / "model.ts", ranges=ranges))
        onnx_path = export_onnx(module, folder / "model.onnx", ranges=ranges)
        sessions = {f"onnxruntime_{level}": OnnxForecast(onnx_path, args.threads, level) for level in LEVELS}
        if int8 and not args.no_int8:
            q = quantized(onnx_path, folder)
            sessions |= {
                f"onnxruntime_int8_{level}": OnnxForecast(q, args.threads, level) for level in ("basic", "all")
            }

        imu1, dvl1 = data["imu"][:1], data["dvl_past"][:1]
        imu1_t, dvl1_t = torch.from_numpy(imu1), torch.from_numpy(dvl1)

        def eager():
            with torch.inference_mode():
                return module(imu1_t, dvl1_t)

        def torchscript():
            with torch.inference_mode():
                return ts(imu1_t, dvl1_t)

        calls = {"eager": eager, "torchscript": torchscript}
        calls |= {name: (lambda s=s: s(imu1, dvl1)) for name, s in sessions.items()}
        reference = forecast(module, data["imu"], data["dvl_past"])
        with torch.no_grad():
            outputs = {
                "eager": reference,
                "torchscript": ts(torch.from_numpy(data["imu"]), torch.from_numpy(data["dvl_past"])).numpy(),
            }
        outputs |= {name: s(data["imu"], data["dvl_past"]) for name, s in sessions.items()}
        times = time_rounds(calls, args.calls, args.warmup)

    result = {}
    for name, (wall, cpu) in times.items():
        ms, cpu_ms = sorted(1e3 * t for t in wall), sorted(1e3 * t for t in cpu)
        diff = outputs[name].astype(np.float64) - reference
        entry = {
            "median_ms": round(statistics.median(ms), 4),
            "p90_ms": round(ms[int(0.9 * (len(ms) - 1))], 4),
            "p99_ms": round(ms[int(0.99 * (len(ms) - 1))], 4),
            "min_ms": round(ms[0], 4),
            "cpu_median_ms": round(statistics.median(cpu_ms), 4),
            "cpu_p90_ms": round(cpu_ms[int(0.9 * (len(cpu_ms) - 1))], 4),
            "max_abs_diff_mps": float(np.abs(diff).max()),
            "rms_diff_mps": float(np.sqrt(np.mean(diff**2))),
        }
        if "target" in data:
            rmse = speed_metrics(data["target"], outputs[name])["rmse"]
            entry["speed_rmse_change_mps"] = rmse - speed_metrics(data["target"], reference)["rmse"]
        result[name] = entry
    exact = [n for n, e in result.items() if e["max_abs_diff_mps"] <= EXACT_MPS]
    print(
        json.dumps(
            {
                "model": described,
                "config": dict(module.hparams.model),
                "inputs": {"imu": [1, *data["imu"].shape[1:]], "dvl": [1, *data["dvl_past"].shape[1:]]},
                "accuracy_rows": rows,
                "threads": args.threads,
                "calls": args.calls,
                "runtimes": result,
                "onboard_path": min(exact, key=lambda n: result[n]["median_ms"]),
                "fastest": min(result, key=lambda n: result[n]["median_ms"]),
                "int8_cpu_flags": int8,
                "torch": torch.__version__,
                "onnxruntime": __import__("onnxruntime").__version__,
                "machine": f"{platform.machine()}, {os.cpu_count()} CPUs",
                "loadavg_1min_at_start": round(load_at_start, 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
