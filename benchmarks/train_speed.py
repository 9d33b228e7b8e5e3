"""Print the train stage's throughput of configured runs on this machine, this commit's against an older one's.

    python benchmarks/train_speed.py [--against f11bd82] [--fold Trajectory1] [--runs 27] [--base-runs 4]

Each commit is checked out in a worktree of its own under a temporary folder, builds its data with its own
`dvc repro split`, and trains configured runs of one fold (seeds 42, 43, ...) the way its train stage does. The
older one runs one process per run, as its DVC matrix did, so its throughput does not depend on how many runs it
trains: `--base-runs` of them, half before this commit's and half after, since the machine's speed drifts over
minutes. This one runs `--runs` in one process (`train.fold=<fold> train.setup=configured`, `train.jobs` of them
side by side), by default the 27 configured runs that the default train stage trains in its one process (9 folds
x 3 seeds, beside the paper setup's 9). What is timed is each command's wall clock, imports, training,
forecasting, export and MLflow included: what a user waits for. samples/s = runs x fit samples x max_epochs /
wall. The two datasets must hold the same arrays of the same shapes and the fold must fit as many samples at
both, so that each run trains on as many samples of the same size; the arrays whose values differ are printed
(f11bd82's levelled acceleration, dataset.levelling, came from another filter). `--against f11bd82` is the main
that issue 30 measured. Run it on an idle machine (the load average at the start is printed); with the defaults
it takes about 10 minutes on 2 cores.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from stbeamsnet.config import load_params
from stbeamsnet.data.samples import load
from stbeamsnet.data.split import fold_samples, read_folds

ROOT = Path(__file__).resolve().parents[1]
CFG = ["--config-dir", ".", "--config-name", "params"]


def environment(tree: Path) -> dict:
    """The shell environment of a worktree: its own sources first, this interpreter's tools on PATH."""
    bin_dir = str(Path(sys.executable).parent)
    return {**os.environ, "PYTHONPATH": f"{tree / 'src'}:{tree}", "PATH": f"{bin_dir}:{os.environ['PATH']}"}


def timed(cmd: list[str], tree: Path, log: Path) -> float:
    """Run cmd in the worktree, its output to log; return its wall clock [s]."""
    t0 = time.perf_counter()
    with open(log, "w") as out:
        done = subprocess.run(cmd, cwd=tree, env=environment(tree), stdout=out, stderr=subprocess.STDOUT)
    if done.returncode:  # the log goes with the temporary folder: its last line comes along
        last = (log.read_text().strip().splitlines() or ["no output"])[-1]
        raise SystemExit(f"{' '.join(cmd[1:])} failed at {tree.name} (exit {done.returncode}): {last}")
    return time.perf_counter() - t0


def checkout(commit: str, tree: Path) -> None:
    """Check `commit` out at `tree` and build its data."""
    added = subprocess.run(
        ["git", "-C", str(ROOT), "worktree", "add", "--detach", str(tree), commit], capture_output=True, text=True
    )
    if added.returncode:
        raise SystemExit(f"{commit}: git cannot check it out: {(added.stderr.strip().splitlines() or ['?'])[-1]}")
    timed([sys.executable, "-m", "dvc", "repro", "split"], tree, tree.parent / f"{tree.name}.data.log")


def differing(a: Path, b: Path) -> list[str]:
    """Return the arrays whose values differ between two datasets; exit unless they hold the same arrays and shapes."""
    x, y = np.load(a), np.load(b)
    shapes = {k: x[k].shape for k in x.files}, {k: y[k].shape for k in y.files}
    if shapes[0] != shapes[1]:
        raise SystemExit(f"{a} and {b} hold different arrays or shapes: their runs do not train the same work")
    return [k for k in sorted(x.files) if not np.array_equal(x[k], y[k])]


def fit_samples(tree: Path, params: dict, name: str) -> int:
    """Return how many samples the fold `name` of a worktree's split trains on."""
    folds = read_folds(tree / params["paths"]["split"])
    if name not in folds:
        raise SystemExit(f"--fold {name}: no such fold; the folds are {', '.join(folds)}")
    samples = load(tree / params["paths"]["dataset"] / "samples.npz")
    return len(fold_samples(samples, folds[name], params["dataset"]["train_on"])[0]["imu"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--against", default="f11bd82", help="the older commit (default: issue 30's main)")
    parser.add_argument("--fold", default="Trajectory1")
    parser.add_argument(
        "--runs", type=int, default=27, help="this commit's configured runs of the fold, in one process"
    )
    parser.add_argument("--base-runs", type=int, default=4, help="the older commit's, one process each")
    args = parser.parse_args()
    seeds = [42 + i for i in range(max(args.runs, args.base_runs))]
    listed = f"train.seeds=[{','.join(map(str, seeds))}]"  # a run's seed must be one of train.seeds
    head_seeds = f"train.seeds=[{','.join(map(str, seeds[: args.runs]))}]"
    load_1min = os.getloadavg()[0]
    with tempfile.TemporaryDirectory(prefix="train_speed_") as tmp:
        base, head = Path(tmp) / "base", Path(tmp) / "head"
        try:
            checkout(args.against, base)
            checkout("HEAD", head)
            params = {name: load_params(tree / "params.yaml") for name, tree in (("base", base), ("head", head))}
            data = [
                tree / params[name]["paths"]["dataset"] / "samples.npz"
                for name, tree in (("base", base), ("head", head))
            ]
            changed = differing(*data)
            p = params["head"]
            n_fit = {
                name: fit_samples(tree, params[name], args.fold) for name, tree in (("base", base), ("head", head))
            }
            if n_fit["base"] != n_fit["head"]:
                raise SystemExit(f"{args.fold}: {args.against} fits {n_fit['base']} samples, HEAD {n_fit['head']}")
            n_fit = n_fit["head"]

            def base_run(seed: int) -> float:
                cmd = [sys.executable, "-m", "pipeline.train", *CFG, f"train.fold={args.fold}", listed]
                return timed([*cmd, f"train.seed={seed}"], base, Path(tmp) / f"base_{seed}.log")

            # The machine's speed drifts over minutes: half the older runs before this commit's, half after.
            half = args.base_runs // 2
            base_walls = [base_run(s) for s in seeds[:half]]
            head_wall = timed(
                [
                    sys.executable,
                    "-m",
                    "pipeline.train",
                    *CFG,
                    f"train.fold={args.fold}",
                    "train.setup=configured",
                    head_seeds,
                ],
                head,
                Path(tmp) / "head.log",
            )
            base_walls += [base_run(s) for s in seeds[half : args.base_runs]]
        finally:
            for tree in (base, head):
                subprocess.run(
                    ["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], capture_output=True
                )
    runs = {"base": args.base_runs, "head": args.runs}
    trained = {name: runs[name] * n_fit * params[name]["train"]["max_epochs"] for name in params}
    rate = {"base": trained["base"] / sum(base_walls), "head": trained["head"] / head_wall}
    print(
        json.dumps(
            {
                "machine": f"{os.uname().machine}, {os.cpu_count()} threads",
                "loadavg_1min_at_start": round(load_1min, 2),
                "fold": args.fold,
                "fit_samples": n_fit,
                "dataset_arrays_that_differ": changed,
                "against": args.against,
                "base": {
                    "threads": params["base"]["train"]["threads"],
                    "max_epochs": params["base"]["train"]["max_epochs"],
                    "run_walls_s": [round(w, 1) for w in base_walls],
                    "samples_per_s": round(rate["base"], 1),
                },
                "head": {
                    "threads": p["train"]["threads"],
                    "jobs": p["train"].get("jobs", 1),
                    "max_epochs": p["train"]["max_epochs"],
                    "runs": args.runs,
                    "wall_s": round(head_wall, 1),
                    "per_run_s": round(head_wall / args.runs, 1),
                    "samples_per_s": round(rate["head"], 1),
                },
                "ratio": round(rate["head"] / rate["base"], 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
