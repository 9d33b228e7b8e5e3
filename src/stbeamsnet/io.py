"""Atomic outputs, JSON files and the digest that identifies a set of samples."""

from __future__ import annotations

import contextlib
import hashlib
import json
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_dir(path: Path):
    """Yield a temporary sibling folder that replaces `path` only when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    tmp.chmod(0o777 & ~_umask())  # mkdtemp's 0700 would make the output private
    try:
        yield tmp
        old = path.with_name(f".{path.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        if path.exists():
            path.rename(old)
        tmp.rename(path)
        shutil.rmtree(old, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def atomic_file(path: Path, mode: str = "w"):
    """Yield a temporary sibling file object renamed onto `path` when the block succeeds."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp's 0600 would make the output private
    try:
        with os.fdopen(fd, mode) as f:
            yield f
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def write_json(path: Path, data) -> None:
    """Write `data` as indented JSON, atomically."""
    with atomic_file(path) as f:
        json.dump(data, f, indent=2)
        f.write("\n")


def read_json(path: Path):
    """Return the JSON content of `path`."""
    with open(path) as f:
        return json.load(f)


def digest(samples: dict, keys=("imu", "dvl_past", "target")) -> str:
    """Return the SHA-256 hex digest of the arrays `keys` of a set of samples: equal data, equal digest."""
    h = hashlib.sha256()
    for key in keys:
        h.update(np.ascontiguousarray(samples[key]).tobytes())
    return h.hexdigest()
