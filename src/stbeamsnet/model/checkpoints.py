"""A training run's checkpoint folder: whose run it holds (its fingerprint) and whether it is whole to resume from."""

from __future__ import annotations

import shutil
import warnings
import zipfile
from pathlib import Path


def forget_other_runs(ckpt_dir: Path, key: str) -> None:
    """Empty `ckpt_dir` unless its checkpoints belong to the run identified by `key`."""
    stamp = ckpt_dir / "fingerprint.txt"
    if stamp.exists() and stamp.read_text().strip() == key:
        return
    shutil.rmtree(ckpt_dir, ignore_errors=True)
    ckpt_dir.mkdir(parents=True)
    stamp.write_text(key + "\n")


def intact(ckpt_dir: Path, key: str) -> bool:
    """Return whether the checkpoints in `ckpt_dir` are whole; if one is not, warn and empty the folder.

    Lightning writes a checkpoint in place, so a kill during the write leaves it cut short, and resuming
    from it would crash the stage. A torch checkpoint is a zip archive: a cut one has no central
    directory, a damaged one fails its CRCs. The fold then restarts from scratch.
    """
    for path in (ckpt_dir / "last.ckpt", ckpt_dir / "best.ckpt"):
        if not path.exists():
            continue
        try:
            with zipfile.ZipFile(path) as archive:
                damaged = archive.testzip()
        except (zipfile.BadZipFile, OSError, EOFError) as err:
            damaged = str(err)
        if damaged is not None:
            warnings.warn(f"{path}: unreadable checkpoint ({damaged}); the fold restarts from scratch", stacklevel=2)
            shutil.rmtree(ckpt_dir, ignore_errors=True)
            ckpt_dir.mkdir(parents=True)
            (ckpt_dir / "fingerprint.txt").write_text(key + "\n")
            return False
    return True
