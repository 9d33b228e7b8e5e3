"""Prints JSON: training throughput, FLOPs, share of the matmul peak, forecast latency, peak RSS.

    python benchmarks/speed.py [--threads 2] [--batch-size 64] [--seconds 10] [--compile] [--bf16] [--parts]

The Table 1 model (the paper setup) and the configured model (model.*: IMU (B, 400, C), its added channels
included) on random data of the real shapes, trained with MSE and Adam (fused, its CPU kernel, as training
uses; plain and foreach Adam alongside). For the configured model, "seeds" compares how a fold's seeds can be
trained on this machine: one at a time with 1 or 2 threads, two one-thread runs side by side in forked
processes (what the train stage does, train.jobs), all three as one batched ensemble (torch.func.vmap over
stacked weights), and the batch sizes around train.batch_size. The machine is shared and stalls now and then,
so throughput is the median over short windows, the variants interleaved, and the load average at the start
says whether something else ran. `ratio_of_matmul_peak` is the fused step's achieved FLOP/s over the best
dense float32 matmul's. `--bf16` also times the fused step under bf16 autocast (fp32 master
weights), a change of numerics that training does not make. `--parts` times where a configured one-thread step
goes: each branch, the optimiser, and one IMU-branch attention by five implementations, and both models' whole
step with the fifth, an attention whose backward is written by hand (`OwnAttention`), in place of SDPA's.
"""

import argparse
import copy
import json
import multiprocessing
import os
import platform
import resource
import statistics
import time
import warnings
from concurrent.futures import ProcessPoolExecutor

import torch
import torch.nn.functional as F
from threadpoolctl import threadpool_limits
from torch.func import functional_call, stack_module_state
from torch.nn.attention import SDPBackend, sdpa_kernel
from torch.utils.flop_counter import FlopCounterMode

from stbeamsnet.model.blocks import MultiHeadAttention
from stbeamsnet.model.network import TABLE1, ModelConfig, STBeamsNet, count_parameters, n_input_channels

# vmap has no batching rule for the CPU flash-attention kernel and falls back to a loop; that is what is measured.
warnings.filterwarnings("ignore", message=".*batching rule.*")

IMU_LEN, IMU_CH, DVL_LEN, DVL_CH = 100, 6, 3, 3
CONFIGURED = ModelConfig()  # conf's model.*, which a test keeps equal to the dataclass defaults
CONFIGURED_LEN, CONFIGURED_CH = 4 * IMU_LEN, n_input_channels(CONFIGURED)  # train.imu_intervals = 4


def random_batch(B: int, g: torch.Generator, L: int = IMU_LEN, C: int = IMU_CH):
    """Returns random normalised IMU windows, past DVL vectors and targets for B samples."""
    imu = torch.randn(B, L, C, generator=g)
    dvl = torch.randn(B, DVL_LEN, DVL_CH, generator=g)
    return imu, dvl, torch.randn(B, 3, generator=g)


def fused_step(model, B: int, g: torch.Generator, L: int = CONFIGURED_LEN, C: int = CONFIGURED_CH):
    """Returns one fused-AdamW + MSE training step of `model` (the configured one's IMU shape unless L, C say
    otherwise) on a random batch of B, its batch (imu, dvl) and its optimiser."""
    imu, dvl, y = random_batch(B, g, L, C)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3, fused=True)

    def step():
        opt.zero_grad(set_to_none=True)
        F.mse_loss(model(imu, dvl), y).backward()
        opt.step()

    return step, (imu, dvl), opt


def step_rate(model, B: int, seconds: float, threads: int, seed: int = 0) -> float:
    """Returns the median samples/s of fused-AdamW + MSE steps of `model` at batch B on `threads` threads."""
    torch.set_num_threads(threads)
    step, _, _ = fused_step(model, B, torch.Generator().manual_seed(seed))
    return B / statistics.median(time_calls(step, seconds, warmup=3))


def _configured(seed: int) -> STBeamsNet:
    torch.manual_seed(seed)
    return STBeamsNet(CONFIGURED, CONFIGURED_LEN, CONFIGURED_CH, DVL_LEN, DVL_CH)


def _one_thread_run(seed_seconds: tuple[int, float, int]) -> float:
    seed, seconds, B = seed_seconds
    with threadpool_limits(1):
        return step_rate(_configured(seed), B, seconds, threads=1, seed=seed)


def seeds_together(B: int, seconds: float, seeds: int = 3) -> dict:
    """Returns samples/s of the configured model's seeds trained one at a time, side by side, and batched."""
    out = {
        "one_run_2_threads": step_rate(_configured(0), B, seconds, threads=2),
        "one_run_1_thread": step_rate(_configured(0), B, seconds, threads=1),
    }
    with ProcessPoolExecutor(2, mp_context=multiprocessing.get_context("fork")) as pool:
        rates = list(pool.map(_one_thread_run, [(s, seconds, B) for s in range(2)]))
    out["two_runs_side_by_side_1_thread_each"] = sum(rates)
    params, buffers = stack_module_state([_configured(s) for s in range(seeds)])
    params = {k: torch.nn.Parameter(v) for k, v in params.items()}
    base = copy.deepcopy(_configured(0)).to("meta")
    batched = torch.func.vmap(lambda p, b, imu, dvl: functional_call(base, (p, b), (imu, dvl)))
    g = torch.Generator().manual_seed(0)
    imu, dvl, y = (t.expand(seeds, *t.shape).contiguous() for t in random_batch(B, g, CONFIGURED_LEN, CONFIGURED_CH))
    opt = torch.optim.AdamW(params.values(), lr=1e-3, fused=True)

    def step():
        opt.zero_grad(set_to_none=True)
        F.mse_loss(batched(params, buffers, imu, dvl), y).backward()
        opt.step()

    for threads in (1, 2):
        torch.set_num_threads(threads)
        out[f"vmap_{seeds}_seeds_{threads}_threads"] = seeds * B / statistics.median(time_calls(step, seconds, 3))
    for size in (32, 128, 256):
        out[f"one_run_1_thread_batch_{size}"] = step_rate(_configured(0), size, seconds, threads=1)
    return {k: round(v, 1) for k, v in out.items()}


class OwnAttention(torch.autograd.Function):
    """softmax(Q K^T / sqrt(d)) V per head on (B, N, D) tensors: batched matmuls over contiguous (B h, N, d)
    copies and a backward by hand, the candidate to SDPA's CPU flash kernel, which is tiled for long sequences
    where the configured model's IMU branch has 39 tokens and heads of 8."""

    @staticmethod
    def forward(ctx, q, k, v, h: int):
        B, _, D = q.shape
        d = D // h

        def heads(t):  # (B, N, D) -> (B h, N, d), contiguous
            return t.view(B, t.shape[1], h, d).transpose(1, 2).reshape(B * h, t.shape[1], d)

        q, k, v = heads(q) * d**-0.5, heads(k), heads(v)
        p = torch.bmm(q, k.transpose(1, 2)).softmax(-1)  # (B h, Nq, Nk)
        ctx.save_for_backward(q, k, v, p)
        ctx.h = h
        return torch.bmm(p, v).view(B, h, -1, d).transpose(1, 2).reshape(B, -1, D)

    @staticmethod
    def backward(ctx, do):
        q, k, v, p = ctx.saved_tensors
        B, _, D = do.shape
        h, d = ctx.h, D // ctx.h

        def heads(t):
            return t.view(B, t.shape[1], h, d).transpose(1, 2).reshape(B * h, t.shape[1], d)

        def merge(t):
            return t.view(B, h, t.shape[1], d).transpose(1, 2).reshape(B, t.shape[1], D)

        do = heads(do)
        ds = torch._softmax_backward_data(torch.bmm(do, v.transpose(1, 2)), p, -1, p.dtype)
        dq = torch.bmm(ds, k) * d**-0.5
        return merge(dq), merge(torch.bmm(ds.transpose(1, 2), q)), merge(torch.bmm(p.transpose(1, 2), do)), None


def own_attention_forward(self, x, y):
    """MultiHeadAttention.forward with `OwnAttention` in place of SDPA: the same arithmetic, rounded otherwise."""
    return self.o(OwnAttention.apply(self.q(x), self.k(y), self.v(y), self.h))


def sdpa_or_own(model, B: int, g: torch.Generator, L: int, C: int, seconds: float, rounds: int = 6) -> dict:
    """Returns the median ms of `model`'s fused-AdamW step with SDPA's attention and with `OwnAttention`,
    interleaved in `rounds` rounds so that the machine's drift falls on both alike."""
    step, _, _ = fused_step(model, B, g, L, C)
    times = {"sdpa": [], "own_attention": []}
    sdpa_forward = MultiHeadAttention.forward
    try:
        for _ in range(rounds):
            for name, forward in (("sdpa", sdpa_forward), ("own_attention", own_attention_forward)):
                MultiHeadAttention.forward = forward
                times[name] += time_calls(step, seconds / rounds, warmup=2)
    finally:
        MultiHeadAttention.forward = sdpa_forward
    return {f"step_{name}_ms": round(1e3 * statistics.median(t), 2) for name, t in times.items()}


def step_parts(B: int, seconds: float) -> dict:
    """Returns where a configured one-thread training step goes [ms, median]: the whole fused-AdamW step, each
    branch's forward + backward, the optimiser, and one IMU-branch attention's forward + backward by SDPA's flash
    and math backends, by plain matmuls and softmax, by that plain attention under torch.compile and by
    `OwnAttention`; then each model's whole step with SDPA against `OwnAttention` (`sdpa_or_own`)."""
    torch.set_num_threads(1)
    model = _configured(0)
    g = torch.Generator().manual_seed(0)
    step, (imu, dvl), opt = fused_step(model, B, g)
    parts = {
        "step": step,
        "imu_branch": lambda: model.imu_branch(imu).sum().backward(),
        "dvl_branch": lambda: model.dvl_branch(dvl).sum().backward(),
        "optimizer": opt.step,
    }
    # The IMU encoder's self-attention: its tokens and heads as the configured model has them.
    h, D = CONFIGURED.h, CONFIGURED.D
    N = model.imu_branch.embed(imu).shape[1]
    q, k, v = (torch.randn(B, N, D, generator=g, requires_grad=True) for _ in range(3))

    def heads(t):
        return t.view(B, N, h, D // h).transpose(1, 2)

    def plain(q, k, v):
        scores = heads(q) @ heads(k).transpose(-1, -2) * (D // h) ** -0.5
        return scores.softmax(-1) @ heads(v)

    def sdpa(backend):
        with sdpa_kernel(backend):
            F.scaled_dot_product_attention(heads(q), heads(k), heads(v)).sum().backward()

    t0 = time.perf_counter()
    compiled = torch.compile(plain, dynamic=False)
    compiled(q, k, v).sum().backward()
    compile_s = time.perf_counter() - t0
    parts.update(
        {
            "attention_flash": lambda: sdpa(SDPBackend.FLASH_ATTENTION),
            "attention_math": lambda: sdpa(SDPBackend.MATH),
            "attention_plain": lambda: plain(q, k, v).sum().backward(),
            "attention_plain_compiled": lambda: compiled(q, k, v).sum().backward(),
            "attention_own_backward": lambda: OwnAttention.apply(q, k, v, h).sum().backward(),
        }
    )
    out = {f"{name}_ms": round(1e3 * statistics.median(time_calls(f, seconds, 3)), 2) for name, f in parts.items()}
    torch.manual_seed(0)
    table1 = STBeamsNet(TABLE1, IMU_LEN, IMU_CH, DVL_LEN, DVL_CH)
    whole = {
        "configured": sdpa_or_own(model, B, g, CONFIGURED_LEN, CONFIGURED_CH, 4 * seconds),
        "table1": sdpa_or_own(table1, B, g, IMU_LEN, IMU_CH, 4 * seconds),
    }
    return {"tokens": N, "heads": h, **out, "attention_compile_s": round(compile_s, 1), "whole_step": whole}


def count_flops(model, imu, dvl, y) -> tuple[int, int]:
    """Returns the FLOPs of one forward and of one forward + backward on this batch."""
    # FlopCounterMode has no formula for the CPU flash-attention kernels and counts them as
    # zero; the math backend runs the same attention as matmuls that it does count.
    with sdpa_kernel(SDPBackend.MATH):
        with FlopCounterMode(display=False) as fc:
            model(imu, dvl)
        fwd = fc.get_total_flops()
        with FlopCounterMode(display=False) as fc:
            F.mse_loss(model(imu, dvl), y).backward()
    model.zero_grad(set_to_none=True)
    return fwd, fc.get_total_flops()


def time_calls(f, seconds: float, warmup: int = 5) -> list[float]:
    """Returns the durations [s] of repeated calls of f over about `seconds`, after warm-up."""
    for _ in range(warmup):
        f()
    times, t_end = [], time.perf_counter() + seconds
    while time.perf_counter() < t_end:
        t0 = time.perf_counter()
        f()
        times.append(time.perf_counter() - t0)
    return times


def train_rates(model, imu, dvl, y, seconds: float, bf16: bool, windows: int = 10) -> dict[str, list[float]]:
    """Returns the samples/s of each window of Adam + MSE steps, the Adam variants interleaved."""
    params = list(model.parameters())
    # On CPU tensors Adam defaults to its per-tensor loop ("plain"); foreach and fused are opt-in.
    opts = {
        "fused": (torch.optim.Adam(params, lr=1e-3, fused=True), False),
        "plain": (torch.optim.Adam(params, lr=1e-3, foreach=False), False),
        "foreach": (torch.optim.Adam(params, lr=1e-3, foreach=True), False),
    }
    if bf16:
        opts["fused_bf16_autocast"] = (torch.optim.Adam(params, lr=1e-3, fused=True), True)

    def step(opt, autocast):
        opt.zero_grad(set_to_none=True)
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
            out = model(imu, dvl)
        F.mse_loss(out.float(), y).backward()
        opt.step()

    rates = {name: [] for name in opts}
    for _ in range(windows):
        for name, (opt, autocast) in opts.items():
            times = time_calls(lambda o=opt, a=autocast: step(o, a), seconds / windows / len(opts), warmup=2)
            rates[name].append(imu.shape[0] * len(times) / sum(times))
    return rates


def matmul_flops(seconds: float) -> dict[int, float]:
    """Returns the dense float32 matmul FLOP/s (median call) for square sizes 1024..2048."""
    rates = {}
    for n in (1024, 1536, 2048):
        a, b = torch.randn(n, n), torch.randn(n, n)
        rates[n] = 2 * n**3 / statistics.median(time_calls(lambda a=a, b=b: a @ b, seconds / 3, warmup=2))
    return rates


def compiled_latency(model, imu, dvl, seconds: float) -> dict:
    """Returns the median latency [ms] of the inductor-compiled forecast and its gap to eager."""
    import torch._inductor.config as inductor

    # Freezing folds the weights in as constants; the C++ wrapper drops the Python launcher.
    inductor.freezing, inductor.cpp_wrapper = True, True
    with torch.no_grad():
        t0 = time.perf_counter()
        fast = torch.compile(model, dynamic=False)
        out = fast(imu, dvl)
        compile_s = time.perf_counter() - t0
        lat = time_calls(lambda: fast(imu, dvl), seconds, warmup=50)
        return {
            "compiled_forecast_latency_ms_1thread_median": round(1e3 * statistics.median(lat), 3),
            "compiled_compile_s": round(compile_s, 1),
            "compiled_max_abs_diff_to_eager": float((out - model(imu, dvl)).abs().max()),
            "compiled_repeatable": bool(torch.equal(fast(imu, dvl), fast(imu, dvl))),
        }


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=torch.get_num_threads())
    p.add_argument("--batch-size", type=int, default=64)
    p.add_argument("--seconds", type=float, default=10.0, help="length of each measurement")
    p.add_argument(
        "--compile",
        action="store_true",
        help="also time the forecast of torch.compile(freezing, C++ wrapper); about 20 s to compile",
    )
    p.add_argument("--bf16", action="store_true", help="also time training under bf16 autocast")
    p.add_argument(
        "--parts",
        action="store_true",
        help="also time the configured step's parts and one attention four ways; about 20 s to compile one",
    )
    args = p.parse_args()
    load_at_start = os.getloadavg()[0]
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    g = torch.Generator().manual_seed(0)
    B = args.batch_size

    model = STBeamsNet(TABLE1, IMU_LEN, IMU_CH, DVL_LEN, DVL_CH)
    imu, dvl, y = random_batch(B, g)
    fwd, fwd_bwd = count_flops(model, imu, dvl, y)
    flops_per_sample = fwd_bwd / B
    mm = matmul_flops(args.seconds)
    mm_peak = max(mm.values())
    rates = train_rates(model, imu, dvl, y, 2 * args.seconds, args.bf16)
    rate = statistics.median(rates["fused"])
    achieved = flops_per_sample * rate

    # The configured model: its FLOPs per sample, its rate and share of the peak, then how its seeds train.
    configured = _configured(0)
    c_imu, c_dvl, c_y = random_batch(B, g, CONFIGURED_LEN, CONFIGURED_CH)
    c_flops = count_flops(configured, c_imu, c_dvl, c_y)[1] / B
    seeds = seeds_together(B, args.seconds / 2)
    best = max(seeds["two_runs_side_by_side_1_thread_each"], seeds["one_run_2_threads"])
    torch.set_num_threads(args.threads)

    model.eval()
    imu1, dvl1, _ = random_batch(1, g)
    torch.set_num_threads(1)
    with torch.inference_mode():
        lat = time_calls(lambda: model(imu1, dvl1), args.seconds / 2, warmup=50)
    compiled = {}
    if args.compile:
        compiled = compiled_latency(model, imu1, dvl1, args.seconds / 2)
    parts = {"configured_step_parts_1_thread": step_parts(B, args.seconds / 4)} if args.parts else {}
    torch.set_num_threads(args.threads)

    print(
        json.dumps(
            {
                "machine": f"{platform.machine()}, {torch.get_num_threads()} threads",
                "torch": torch.__version__,
                "batch_size": B,
                "parameters": count_parameters(model),
                "train_samples_per_s": round(rate, 1),
                "train_samples_per_s_best_window": round(max(rates["fused"]), 1),
                "ratio_of_matmul_peak": round(achieved / mm_peak, 3),
                **{f"train_samples_per_s_{k}_adam": round(statistics.median(v), 1) for k, v in rates.items()},
                "flops_per_sample_forward": fwd // B,
                "flops_per_sample_train_step": fwd_bwd // B,
                "achieved_gflops": round(achieved / 1e9, 1),
                "matmul_gflops": {str(n): round(r / 1e9, 1) for n, r in mm.items()},
                "forecast_latency_ms_1thread_median": round(1e3 * statistics.median(lat), 3),
                "forecast_latency_ms_1thread_p90": round(1e3 * sorted(lat)[int(0.9 * len(lat))], 3),
                **compiled,
                "configured": {
                    "parameters": count_parameters(configured),
                    "flops_per_sample_train_step": int(c_flops),
                    "train_samples_per_s_one_run": seeds["one_run_2_threads"],
                    "ratio_of_matmul_peak_one_run": round(c_flops * seeds["one_run_2_threads"] / mm_peak, 3),
                    "train_samples_per_s_best": best,
                    "ratio_of_matmul_peak_best": round(c_flops * best / mm_peak, 3),
                    "seeds": seeds,
                },
                **parts,
                "peak_rss_mib": round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1),
                "loadavg_1min_at_start": round(load_at_start, 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
