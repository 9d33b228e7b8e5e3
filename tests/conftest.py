"""Shared test set-up: tests/ is on sys.path, so test modules import the helpers in tables.py.

`postgres` starts a throw-away PostgreSQL cluster on 127.0.0.1 for the tests that need a real
server (Optuna workers on many machines, an MLflow backend store); `postgres_url` gives a test an
empty database of its own on it, `postgres_db` as many as it asks for. The server is Debian's
PostgreSQL package (`dpkg -L postgresql-15`), not a pip package that ships one: it is the build a team
runs, it was already on these machines, and .ci/run installs it with apt-get where it is missing.
"""

import glob
import os
import shutil
import subprocess
import tempfile
import time
import uuid
from pathlib import Path

import pytest

from tiny_project import free_port

INSTALL = "apt-get install -y postgresql (Debian; .ci/run does it)"


def _server_bin() -> Path | None:
    found = sorted(glob.glob("/usr/lib/postgresql/*/bin/initdb"))
    if found:
        return Path(found[-1]).parent
    initdb = shutil.which("initdb")
    return Path(initdb).parent if initdb else None


def _missing(reason: str):
    # CI installs the server (.ci/run), so there a missing one is a failure, never a skip.
    if os.environ.get("CI"):
        pytest.fail(f"{reason}; CI must provide it: {INSTALL}")
    pytest.skip(f"{reason}; install it with {INSTALL}")


@pytest.fixture(scope="session")
def postgres():
    """Yield the base URL (postgresql+psycopg://user@127.0.0.1:port) of a throw-away cluster."""
    bindir = _server_bin()
    if bindir is None:
        _missing("PostgreSQL server binaries (initdb, pg_ctl) not found")
    try:
        import psycopg  # noqa: F401
    except ImportError:
        _missing("the psycopg driver is not installed (pip install -r requirements.lock)")
    data = Path(tempfile.mkdtemp(prefix="stbeamsnet-pg-"))
    # The server refuses to run as root: as root, it runs as the `postgres` user.
    as_user = ["runuser", "-u", "postgres", "--"] if os.geteuid() == 0 else []
    if as_user:
        shutil.chown(data, "postgres")
    port = free_port()
    run = dict(check=True, capture_output=True, text=True)
    subprocess.run([*as_user, bindir / "initdb", "-D", data / "db", "-U", "tests", "-A", "trust"], **run)
    options = f"-h 127.0.0.1 -p {port} -k {data} -c fsync=off -c max_connections=200"
    subprocess.run(
        [*as_user, bindir / "pg_ctl", "-D", data / "db", "-o", options, "-l", data / "log", "-w", "start"], **run
    )
    try:
        yield f"postgresql+psycopg://tests@127.0.0.1:{port}"
    finally:
        subprocess.run([*as_user, bindir / "pg_ctl", "-D", data / "db", "-m", "immediate", "stop"], capture_output=True)
        shutil.rmtree(data, ignore_errors=True)


@pytest.fixture
def postgres_db(postgres):
    """Return a function that creates a new, empty database on the throw-away cluster and returns its URL."""
    import psycopg

    def create() -> str:
        name = f"t{uuid.uuid4().hex[:12]}"
        deadline = time.monotonic() + 30
        while True:
            try:
                with psycopg.connect(postgres.replace("+psycopg", "") + "/postgres", autocommit=True) as db:
                    db.execute(f"create database {name}")
                return f"{postgres}/{name}"
            except psycopg.OperationalError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.2)

    return create


@pytest.fixture
def postgres_url(postgres_db):
    """Return the URL of a new, empty database on the throw-away cluster."""
    return postgres_db()
