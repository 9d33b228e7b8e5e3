"""The pipeline's stages, one module each: `python -m pipeline.<stage>` (dvc.yaml runs them)."""

import atexit
import gc
import logging
import os
import signal
import sys


class _NoAdverts(logging.Filter):
    """Drops Lightning's per-Trainer advert for its hosted logger; every other record passes."""

    def filter(self, record: logging.LogRecord) -> bool:
        return "litlogger" not in record.getMessage()


# Lightning logs through whichever of the two rank-zero loggers it set last.
for name in ("lightning.pytorch.utilities.rank_zero", "lightning.fabric.utilities.rank_zero"):
    logging.getLogger(name).addFilter(_NoAdverts())
# The `lightning` package prints its records with a handler of its own and also passes them up to the root
# logger, where Hydra's handler prints them again: every Trainer's lines came twice. Lightning's handler
# alone prints them (its import leaves this flag as it finds it).
logging.getLogger("lightning").propagate = False


# A stage that got SIGINT must never exit 0, or DVC would record its half-done outputs as done.
# KeyboardInterrupt reaches Lightning (which exits 1) or the top level, unless a library on the way
# swallows it; the flag makes the exit status say so whatever happened in between.
_interrupted = False


def _on_sigint(signum, frame):
    global _interrupted
    _interrupted = True
    raise KeyboardInterrupt


def _at_exit() -> None:
    if _interrupted:
        sys.stdout.flush()  # os._exit skips the interpreter's own flush
        sys.stderr.flush()
        os._exit(128 + signal.SIGINT)
    # Registered before any library's handler, this runs after all of them. The interpreter's last
    # garbage collection of torch's, Lightning's and MLflow's objects took 1.3 to 3.5 s of every stage
    # process (36 train entries in the default run); frozen, they are left to the OS to free.
    gc.freeze()


signal.signal(signal.SIGINT, _on_sigint)
atexit.register(_at_exit)
