import numpy as np
import pytest
import torch

from stbeamsnet.data.dataset import DatasetConfig, OutageConfig, build_windows
from stbeamsnet.data.samples import concat
from stbeamsnet.data.split import fit_stats
from stbeamsnet.model.network import ModelConfig
from stbeamsnet.model.training import TrainConfig, fit, forecast, load_module
from tables import mission_table

TINY = ModelConfig(D=8, h=2, ffe=16, b=1, k=1)


def samples(seeds):
    return concat(
        [
            build_windows(
                mission_table(40, window=10, seed=s),
                f"M{s}",
                DatasetConfig(),
                OutageConfig(),
                np.random.default_rng(s),
                window=10,
            )
            for s in seeds
        ]
    )


TRAIN, VAL = samples([1, 2]), samples([3])
STATS = fit_stats(TRAIN["imu"], TRAIN["target"])


def weights(module):
    return torch.cat([p.detach().flatten() for p in module.state_dict().values() if p.is_floating_point()])


def test_same_seed_same_numbers_exactly(tmp_path):
    cfg = TrainConfig(max_epochs=2, batch_size=16, patience=5)
    a = fit(TRAIN, VAL, STATS, TINY, cfg, seed=7, progress=False)
    b = fit(TRAIN, VAL, STATS, TINY, cfg, seed=7, progress=False)
    c = fit(TRAIN, VAL, STATS, TINY, cfg, seed=8, progress=False)
    assert torch.equal(weights(a), weights(b))
    assert not torch.equal(weights(a), weights(c))
    fa, fb = forecast(a, VAL["imu"], VAL["dvl_past"]), forecast(b, VAL["imu"], VAL["dvl_past"])
    assert np.array_equal(fa, fb) and fa.shape == (len(VAL["target"]), 3)


def test_resumed_run_equals_an_unbroken_one(tmp_path):
    cfg = TrainConfig(max_epochs=4, batch_size=16, patience=10)
    unbroken = fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path / "a", progress=False)
    fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path / "b", max_epochs=2, progress=False)
    assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=True)["epoch"] == 1
    resumed = fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path / "b", progress=False)
    assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=True)["epoch"] == 3
    assert torch.equal(weights(unbroken), weights(resumed))


def test_checkpoints_of_another_configuration_are_not_resumed(tmp_path):
    cfg = TrainConfig(max_epochs=2, batch_size=16, patience=10)
    fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path, progress=False)
    other = fit(
        TRAIN,
        VAL,
        STATS,
        TINY,
        TrainConfig(max_epochs=2, batch_size=16, patience=10, lr=3e-3),
        seed=3,
        ckpt_dir=tmp_path,
        progress=False,
    )
    fresh = fit(
        TRAIN, VAL, STATS, TINY, TrainConfig(max_epochs=2, batch_size=16, patience=10, lr=3e-3), seed=3, progress=False
    )
    assert torch.equal(weights(other), weights(fresh))


def test_checkpoint_forecasts_from_raw_arrays(tmp_path):
    cfg = TrainConfig(max_epochs=1, batch_size=16)
    module = fit(TRAIN, VAL, STATS, TINY, cfg, seed=1, ckpt_dir=tmp_path, progress=False)
    loaded = load_module(tmp_path / "best.ckpt")
    np.testing.assert_array_equal(
        forecast(module, VAL["imu"], VAL["dvl_past"]), forecast(loaded, VAL["imu"], VAL["dvl_past"])
    )


def test_residual_target_starts_from_the_moving_average():
    cfg = TrainConfig(max_epochs=1, batch_size=16, lr=0.0)
    module = fit(TRAIN, VAL, STATS, TINY, cfg, seed=1, progress=False)
    with torch.no_grad():
        for p in module.net.parameters():
            p.zero_()
    out = forecast(module, VAL["imu"], VAL["dvl_past"])
    expected = VAL["dvl_past"].astype(np.float64).mean(axis=1) + np.array(module.r_mean.tolist())
    np.testing.assert_allclose(out, expected, atol=1e-5)


class _RunsCode:
    """A pickled object whose loading would create `marker`: what a tampered checkpoint could do."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (type(self.marker).touch, (self.marker,))


def test_a_checkpoint_that_would_run_code_is_refused_unrun(tmp_path):
    module = fit(
        TRAIN,
        VAL,
        STATS,
        TINY,
        TrainConfig(max_epochs=1, batch_size=16, threads=1),
        seed=0,
        ckpt_dir=tmp_path / "ckpt",
        progress=False,
    )
    good = torch.load(tmp_path / "ckpt" / "best.ckpt", weights_only=True)
    marker = tmp_path / "ran"
    torch.save({**good, "callbacks": _RunsCode(marker)}, tmp_path / "tampered.ckpt")
    with pytest.raises(Exception, match="Weights only load failed"):
        load_module(tmp_path / "tampered.ckpt")
    assert not marker.exists()
    torch.testing.assert_close(weights(load_module(tmp_path / "ckpt" / "best.ckpt")), weights(module))


def test_training_uses_fused_adam_at_the_configured_rate():
    cfg = TrainConfig(max_epochs=1, batch_size=16, lr=3e-3, threads=1)
    module = fit(TRAIN, VAL, STATS, TINY, cfg, seed=0, progress=False)
    (adam,) = module.trainer.optimizers
    assert isinstance(adam, torch.optim.Adam) and adam.defaults["fused"] is True
    assert adam.param_groups[0]["lr"] == 3e-3
