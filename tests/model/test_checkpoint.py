"""A checkpoint cut short by a kill during its write restarts the fold from scratch, with a warning."""

import pytest
import torch

from stbeamsnet.data.split import fit_stats
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.settings import TrainConfig
from stbeamsnet.model.training import fit
from tables import mission_samples

TINY = ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False)
CFG = TrainConfig(
    target="residual", max_epochs=3, batch_size=16, patience=10, schedule="constant"
)  # a run cut short by max_epochs


def samples(seeds):
    return mission_samples([f"M{s}" for s in seeds], 40, window=10, seeds=seeds)


TRAIN, VAL = samples([1, 2]), samples([3])
STATS = fit_stats(TRAIN["imu"], TRAIN["target"])


def weights(module):
    return torch.cat([p.detach().flatten() for p in module.state_dict().values() if p.is_floating_point()])


@pytest.fixture(scope="module")
def unbroken(tmp_path_factory):
    return fit(TRAIN, VAL, STATS, TINY, CFG, seed=3, ckpt_dir=tmp_path_factory.mktemp("unbroken"), progress=False)


@pytest.mark.parametrize("name, keep", [("last.ckpt", 0.5), ("last.ckpt", 0.0), ("best.ckpt", 0.9)])
def test_truncated_checkpoint_restarts_the_fold_from_scratch(tmp_path, unbroken, name, keep):
    fit(TRAIN, VAL, STATS, TINY, CFG, seed=3, ckpt_dir=tmp_path / "b", max_epochs=2, progress=False)
    path = tmp_path / "b" / name
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * keep)])  # killed while Lightning wrote it
    with pytest.warns(UserWarning, match=rf"{name}: unreadable checkpoint \(.*\); the fold restarts from scratch"):
        restarted = fit(TRAIN, VAL, STATS, TINY, CFG, seed=3, ckpt_dir=tmp_path / "b", progress=False)
    assert torch.equal(weights(restarted), weights(unbroken))
    assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=True)["epoch"] == 2  # all 3 epochs run anew


def test_whole_checkpoints_still_resume(tmp_path, recwarn):
    fit(TRAIN, VAL, STATS, TINY, CFG, seed=3, ckpt_dir=tmp_path, max_epochs=1, progress=False)
    fit(TRAIN, VAL, STATS, TINY, CFG, seed=3, ckpt_dir=tmp_path, max_epochs=2, progress=False)
    assert not [w for w in recwarn if "unreadable checkpoint" in str(w.message)]
    assert torch.load(tmp_path / "last.ckpt", weights_only=True)["epoch"] == 1
