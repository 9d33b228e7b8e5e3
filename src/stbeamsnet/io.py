"""Atomic outputs and the one-line errors every stage ends with on bad input."""
from __future__ import annotations

import contextlib
import functools
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from stbeamsnet.config import ConfigError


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


def one_line_errors(stage):
    """Wrap a stage main: a bad input or configuration prints one line and exits with status 2."""
    from stbeamsnet.rawlog import RawLogError

    @functools.wraps(stage)
    def run(*args, **kwargs):
        try:
            return stage(*args, **kwargs)
        except (RawLogError, ConfigError, ValueError, FileNotFoundError) as err:
            print(f"error: {err}", file=sys.stderr)
            sys.exit(2)

    return run
