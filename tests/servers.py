"""Waiting for a server the tests started: the MLflow tracking server and `mlflow models serve`."""

import time
import urllib.request
from pathlib import Path


def wait_until_up(url: str, proc, log: Path, seconds: float = 180) -> None:
    """Return once `url` answers; fail with the server's log if its process exits or `seconds` pass first."""
    deadline = time.monotonic() + seconds
    while True:
        try:
            urllib.request.urlopen(url, timeout=2)
            return
        except OSError:
            assert proc.poll() is None and time.monotonic() < deadline, log.read_text()[-3000:]
            time.sleep(0.5)
