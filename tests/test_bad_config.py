"""Bad configuration fails fast, before any work, with a message naming the key."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def stage(name: str, *overrides: str) -> subprocess.CompletedProcess:
    """Run `python -m pipeline.<name>` in the repository with Hydra overrides."""
    env = {**os.environ, "HYDRA_FULL_ERROR": "0"}
    return subprocess.run(
        [sys.executable, "-m", f"pipeline.{name}", *overrides, "hydra.run.dir=/tmp/hydra-bad-config"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )


@pytest.mark.parametrize(
    "name, overrides, message",
    [
        ("train", ["model.foo=1"], "Key 'foo' is not in struct"),
        ("train", ["model.D=abc"], "model.D: expected int, got 'abc'"),
        ("train", ["train.fold=Trajectory99"], "train.fold: Trajectory99 is not in split.test_missions"),
        ("train", ["train.seed=7"], "train.seed must be one of the seeds ([42, 43, 44]), got 7"),
        ("train", ["train.export=last"], "train.export must be one of first, every, none, got 'last'"),
        ("train", ["evaluate.prior_epochs=0"], "evaluate.prior_epochs must be > 0 epochs, or null"),
        ("train", ["mlflow.tracking_uri=http://127.0.0.1:9"], "mlflow.tracking_uri: http://127.0.0.1:9 is unreachable"),
        (
            "train",
            ["mlflow.tracking_uri=sqlite:////no/such/folder/mlflow.db"],
            "mlflow.tracking_uri: folder /no/such/folder does not exist",
        ),
        ("dataset", ["dataset.noise.std_mps=-0.1"], "dataset.noise.std_mps must be >= 0, got -0.1"),
        ("dataset", ["outage.period_s=3"], "outage.period_s=3 is too short"),
        ("dataset", ["dataset.n_pastt=3"], "Key 'n_pastt' is not in struct"),
        ("ingest", ["ingest.window=ten"], "ingest.window: expected int, got 'ten'"),
    ],
)
def test_bad_configuration_fails_fast_naming_the_key(name, overrides, message, tmp_path):
    done = stage(name, *overrides)
    assert done.returncode != 0
    assert message in done.stderr + done.stdout
    assert "Traceback" not in done.stderr


def test_split_refuses_a_fold_of_a_missing_mission(tmp_path):
    from stbeamsnet.data.split import make_folds
    from stbeamsnet.errors import ConfigError

    with pytest.raises(ConfigError, match="split.test_missions: Trajectory12 is not an ingested mission"):
        make_folds(["Trajectory1", "Trajectory2", "Trajectory3"], ["Trajectory12"], 1)
