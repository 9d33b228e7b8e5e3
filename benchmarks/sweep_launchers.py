"""Prints JSON: the wall time of one Hydra sweep run serially (basic launcher) and with hydra/launcher=joblib.

    python benchmarks/sweep_launchers.py [--jobs 2] [--threads 2] [--profile tiny] [--rounds 1] [key=value ...]

Builds the profile's data in a temporary folder (simulate, ingest, dataset, split), then times
`python -m pipeline.train -m train.fold=Trajectory1 model.b=1,2,...` (one job per value of b) both
ways, `--rounds` times each, alternated; the speed-up compares the fastest of each. Serially each job
gets all `--threads`; with joblib they are split between the parallel jobs. The times include each
process's start (Python, torch and Lightning imports), which joblib pays once per worker and the basic
launcher once in all.
"""

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from mlflow.tracking import MlflowClient

ROOT = Path(__file__).resolve().parents[1]


def stage(module: str, overrides: list[str]) -> float:
    """Run `python -m pipeline.<module>` from the repository root; return its wall time [s]."""
    start = time.monotonic()
    subprocess.run(
        [sys.executable, "-m", f"pipeline.{module}", *overrides], cwd=ROOT, check=True, capture_output=True, text=True
    )
    return time.monotonic() - start


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--jobs", type=int, default=2)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    parser.add_argument("--profile", default="tiny")
    parser.add_argument("--rounds", type=int, default=1)
    parser.add_argument("overrides", nargs="*", help="more overrides of both sweeps, e.g. train.max_epochs=40")
    args = parser.parse_args()
    load = os.getloadavg()[0]  # other work on the machine slows both ways
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = [
            f"profile={args.profile}",
            f"paths.simulated={tmp / 'raw'}",
            f"data.raw_dir={tmp / 'raw'}",
            f"paths.ingested={tmp / 'ingested'}",
            f"paths.dataset={tmp / 'dataset'}",
            f"paths.split={tmp / 'split'}",
            f"hydra.run.dir={tmp / 'run'}",
        ]
        for module in ("simulate", "ingest", "dataset", "split"):
            stage(module, data)
        b_values = ",".join(str(b) for b in range(1, args.jobs + 1))
        sweep = [
            "-m",
            *data,
            "train.fold=Trajectory1",
            f"model.b={b_values}",
            f"train.threads={args.threads}",
            f"mlflow.tracking_uri=sqlite:///{tmp / 'mlflow.db'}",
            *args.overrides,
        ]
        MlflowClient(f"sqlite:///{tmp / 'mlflow.db'}").create_experiment(
            "st-beamsnet", artifact_location=(tmp / "mlartifacts").as_uri()
        )
        joblib = ["hydra/launcher=joblib", f"hydra.launcher.n_jobs={args.jobs}"]
        seconds = {"serial": [], "joblib": []}
        for i in range(args.rounds):  # alternated, so that a change in the machine's load hits both
            seconds["serial"].append(stage("train", [*sweep, f"hydra.sweep.dir={tmp / f'serial{i}'}"]))
            seconds["joblib"].append(stage("train", [*sweep, f"hydra.sweep.dir={tmp / f'joblib{i}'}", *joblib]))
    print(
        json.dumps(
            {
                "jobs": args.jobs,
                "threads": args.threads,
                "profile": args.profile,
                "overrides": args.overrides,
                "cpus": os.cpu_count(),
                "load_average_at_start": load,
                "seconds": {k: [round(v, 1) for v in times] for k, times in seconds.items()},
                "speed_up": round(min(seconds["serial"]) / min(seconds["joblib"]), 2),
            },
            indent=2,
        )
    )


if __name__ == "__main__":
    main()
