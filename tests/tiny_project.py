"""A tiny project for the stages run as processes (server, launchers): inputs in a folder, Hydra overrides."""

import contextlib
import os
import socket
import subprocess
import sys
from pathlib import Path

from stbeamsnet.data.split import make_split
from tables import mission_samples, save_dataset

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ["Trajectory1", "Trajectory2", "Trajectory3"]


def free_port() -> int:
    """Return a TCP port on 127.0.0.1 that nothing listens on now."""
    with contextlib.closing(socket.socket()) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def tiny_inputs(
    folder: Path, test_missions: tuple[str, ...] = ("Trajectory1", "Trajectory2"), relative_outs: bool = False
) -> list[str]:
    """Write three small missions' samples and the folds of `test_missions` under `folder`; return the
    overrides that point every stage's paths there (the outs' only with `relative_outs` false), on
    profile=tiny and one torch thread."""
    (folder / "dataset").mkdir(parents=True)
    save_dataset(mission_samples(MISSIONS, 48, offset_step=0.1), folder / "dataset")
    make_split(folder / "dataset", folder / "split", list(test_missions), 1, train_on="all")
    outs = ("models", "forecasts", "predictions", "fold_metrics", "horizon", "tuning", "figures")
    return [
        f"paths.dataset={folder / 'dataset'}",
        f"paths.split={folder / 'split'}",
        # A sweep writes its jobs' outs under their folders: only there if the paths are relative.
        *([] if relative_outs else [f"paths.{k}={folder / k}" for k in outs]),
        *([] if relative_outs else [f"paths.metrics={folder / 'metrics.json'}"]),
        *([] if relative_outs else [f"paths.horizon_metrics={folder / 'horizon.json'}"]),
        f"data.raw_dir={folder / 'raw'}",  # not the simulator's folder: no navigation-frame check
        "profile=tiny",
        f"split.test_missions=[{','.join(test_missions)}]",
        "horizon.max_s=10",
        "ingest.window=8",  # the samples' IMU interval
        "train.seeds=[42]",  # one seed: a child run per fold
        "train.threads=1",
        f"hydra.run.dir={folder / 'hydra'}",
        f"hydra.sweep.dir={folder / 'multirun'}",
    ]


def stage(module: str, overrides: list[str], **popen) -> subprocess.Popen:
    """Start `python -m pipeline.<module>` from the repository root with `overrides`."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), os.environ.get("PYTHONPATH", "")])}
    return subprocess.Popen(
        [sys.executable, "-m", f"pipeline.{module}", *overrides],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        **popen,
    )


def finish(proc: subprocess.Popen, timeout_s: float = 300) -> str:
    """Return the output of `proc` once it has exited 0; fail with its output otherwise."""
    out, _ = proc.communicate(timeout=timeout_s)
    assert proc.returncode == 0, out[-4000:]
    return out
