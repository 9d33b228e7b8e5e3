"""The training runs of one process side by side: every fold's seeds and setups, each in a forked worker.

On 2 cores a training run of the configured model took 813 samples/s on one thread or on two, and two
one-thread runs side by side 1,371 in all (benchmarks/speed.py): the network's matmuls are too small for a
second thread to pay. Batching the three seeds into one model (torch.func.vmap over stacked weights) took 712
on one thread and 851 on two. So the train stage runs its runs `train.jobs` at a time, one thread each.

Hydra's joblib launcher and `dvc exp run --queue -j` run jobs side by side too, but each job is a new
process that imports Lightning, MLflow and the project again (about 9 s) and reads the dataset again. Here
the workers are forked from the process that already did both (`python -c "import pipeline.train"` took 8.7 s),
and the dataset reaches them through a module global rather than pickled. The parent runs no torch
operation before it forks, and each worker caps the thread pools it inherits (threadpoolctl, `_run`). Each
run's numbers depend on its own seed and settings alone, not on what runs beside it or before it in a worker.
"""

from __future__ import annotations

import multiprocessing
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass

from threadpoolctl import threadpool_limits
from tqdm.auto import tqdm

from stbeamsnet.evaluation.folds import FoldOutputs, FoldRun, Tracking, run_fold


@dataclass(frozen=True)
class Entry:
    """One training run of the process: a fold x setup x seed and where its outputs go."""

    run: FoldRun
    stats: dict  # the fold's normalisation statistics (split stage)
    outputs: FoldOutputs
    track: Tracking | None


_SAMPLES: dict = {}  # the dataset, set before the workers fork


def _run(entry: Entry, progress: bool = False) -> dict:
    # A forked worker inherits OpenMP's and OpenBLAS's two-thread pools: with both workers' pools spinning on 2
    # cores a training step took 224 ms instead of 80 ms. threadpoolctl caps them (torch's own count is set by fit),
    # here too, so that a run's numpy sums are the same whether it runs alone or beside another.
    with threadpool_limits(entry.run.train.threads):
        return run_fold(_SAMPLES["samples"], entry.run, entry.stats, entry.outputs, entry.track, progress=progress)


def warm_imports() -> None:
    """Import what every run imports on first use, once, before the workers fork."""
    import lightning.pytorch.loggers  # noqa: F401
    import matplotlib.pyplot  # noqa: F401
    import mlflow.store.tracking.sqlalchemy_store  # noqa: F401

    import stbeamsnet.model.runtime  # noqa: F401
    import stbeamsnet.model.serving  # noqa: F401
    import stbeamsnet.plots  # noqa: F401


def run_entries(samples: dict, entries: list[Entry], jobs: int) -> list[dict]:
    """Return each entry's metrics (in the order given), the entries trained `jobs` at a time.

    The longest first: a worker takes the next entry when it is free, so the order given is the order
    they start in. With one job (or one entry) they run in this process, with Lightning's progress bar.
    """
    _SAMPLES["samples"] = samples
    if jobs <= 1 or len(entries) <= 1:
        return [_run(entry, progress=True) for entry in entries]
    warm_imports()
    results: list[dict | None] = [None] * len(entries)
    context = multiprocessing.get_context("fork")
    with ProcessPoolExecutor(max_workers=min(jobs, len(entries)), mp_context=context) as pool:
        futures = {pool.submit(_run, entry): i for i, entry in enumerate(entries)}
        try:
            for future in tqdm(as_completed(futures), total=len(futures), desc="training runs", unit="run"):
                results[futures[future]] = future.result()
        except BaseException:
            pool.shutdown(wait=True, cancel_futures=True)
            raise
    return results
