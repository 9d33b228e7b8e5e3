from dataclasses import replace

import lightning as L
import numpy as np
import pytest
import torch

from stbeamsnet.data.beams import NoiseConfig
from stbeamsnet.data.split import fit_stats
from stbeamsnet.errors import ConfigError
from stbeamsnet.model.batches import WindowsDataModule, rolled_out
from stbeamsnet.model.network import ModelConfig, input_channels, integrals, rotation_terms
from stbeamsnet.model.reckoning import carried, carry_share, carry_weights
from stbeamsnet.model.settings import TrainConfig, check_train, exports
from stbeamsnet.model.training import (
    RIDGE_PENALTY,
    channel_stats,
    fit,
    forecast,
    load_module,
)
from tables import mission_samples

TINY = ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=False, levelled=False)
LEVELLED = replace(TINY, levelled=True)  # what train.target=propagated carries the past vectors with


def samples(seeds):
    return mission_samples([f"M{s}" for s in seeds], 40, window=10, seeds=seeds)


TRAIN, VAL = samples([1, 2]), samples([3])
STATS = fit_stats(TRAIN["imu"], TRAIN["target"])
AXES = [1.0, -1.0, 1.0]  # an IMU whose y axis is mirrored against the DVL's, as on the real logs


def weights(module):
    return torch.cat([p.detach().flatten() for p in module.state_dict().values() if p.is_floating_point()])


def test_same_seed_same_numbers_exactly(tmp_path):
    cfg = TrainConfig(target="residual", max_epochs=2, batch_size=16, patience=5)
    a = fit(TRAIN, VAL, STATS, TINY, cfg, seed=7, progress=False)
    b = fit(TRAIN, VAL, STATS, TINY, cfg, seed=7, progress=False)
    c = fit(TRAIN, VAL, STATS, TINY, cfg, seed=8, progress=False)
    assert torch.equal(weights(a), weights(b))
    assert not torch.equal(weights(a), weights(c))
    fa, fb = forecast(a, VAL["imu"], VAL["dvl_past"]), forecast(b, VAL["imu"], VAL["dvl_past"])
    assert np.array_equal(fa, fb) and fa.shape == (len(VAL["target"]), 3)


class StopAfter(L.Callback):
    """Stops training at the end of epoch `epoch`, as a kill between epochs would (last.ckpt is written)."""

    def __init__(self, epoch: int):
        self.epoch = epoch

    def on_train_epoch_end(self, trainer, pl_module):
        if trainer.current_epoch == self.epoch:
            trainer.should_stop = True


@pytest.mark.parametrize(
    "schedule, noise, rollout",
    [
        ("constant", None, 0.0),
        ("onecycle", None, 0.0),
        ("constant", NoiseConfig(), 0.0),
        ("constant", NoiseConfig(), 0.5),
    ],
)
def test_resumed_run_equals_an_unbroken_one(tmp_path, schedule, noise, rollout):
    # The learning-rate schedule, the fresh noise draws and the rollouts resume where they stopped, not from the start.
    cfg = TrainConfig(
        target="residual",
        max_epochs=4,
        batch_size=16,
        patience=10,
        schedule=schedule,
        fresh_noise=noise is not None,
        rollout=rollout,
    )
    unbroken = fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path / "a", progress=False, noise=noise)
    fit(
        TRAIN,
        VAL,
        STATS,
        TINY,
        cfg,
        seed=3,
        ckpt_dir=tmp_path / "b",
        progress=False,
        noise=noise,
        callbacks=[StopAfter(1)],
    )
    assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=True)["epoch"] == 1
    resumed = fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path / "b", progress=False, noise=noise)
    assert torch.load(tmp_path / "b" / "last.ckpt", weights_only=True)["epoch"] == 3
    assert torch.equal(weights(unbroken), weights(resumed))
    if rollout:  # and they change what is learnt, as does their weight in the loss
        plain = fit(TRAIN, VAL, STATS, TINY, replace(cfg, rollout=0.0), seed=3, progress=False, noise=noise)
        assert not torch.equal(weights(unbroken), weights(plain))
        lighter = fit(TRAIN, VAL, STATS, TINY, replace(cfg, rollout_weight=0.3), seed=3, progress=False, noise=noise)
        assert not torch.equal(weights(unbroken), weights(lighter))


def test_rollouts_feed_a_share_of_the_fit_samples_the_models_own_recursive_forecasts():
    module = fit(
        TRAIN, VAL, STATS, TINY, TrainConfig(target="residual", max_epochs=1, batch_size=16), seed=3, progress=False
    )
    past = TRAIN["dvl_past"].astype(np.float32)
    out, rolled = rolled_out(module, TRAIN, past, 0.5, 5, np.random.default_rng(0))
    changed = np.any(out != past, axis=(1, 2))
    assert np.array_equal(rolled == 1, changed) and set(np.unique(rolled)) == {0.0, 1.0}  # the loss weighs these
    # Half of the 4 in 5 samples that are a step or more into an outage.
    assert 0.3 < changed.mean() < 0.5
    first = np.r_[True, (TRAIN["mission"][1:] != TRAIN["mission"][:-1]) | (np.diff(TRAIN["epoch"]) != 1)]
    assert not changed[first].any()  # a mission's first sample has nothing of its own to be fed
    # Where two samples in a row are rolled out, the second's past is the first's shifted by the module's forecast
    # of the first from that past; one that is the first step of its outage keeps the measured vectors older than it.
    chained = np.flatnonzero(changed[1:] & changed[:-1]) + 1
    assert len(chained) > 3
    own = forecast(module, TRAIN["imu"][chained - 1], out[chained - 1])
    np.testing.assert_allclose(out[chained, -1], own, atol=1e-5)
    np.testing.assert_array_equal(out[chained, :-1], out[chained - 1, 1:])
    single = np.flatnonzero(changed[1:] & ~changed[:-1]) + 1
    steps_one = single[np.all(out[single, :-1] == past[single - 1, 1:], axis=(1, 2))]
    assert len(steps_one) > 0
    np.testing.assert_allclose(
        out[steps_one, -1], forecast(module, TRAIN["imu"][steps_one - 1], past[steps_one - 1]), atol=1e-5
    )
    assert np.array_equal(TRAIN["dvl_past"], samples([1, 2])["dvl_past"])  # the caller's arrays stay as they were
    with pytest.raises(ConfigError, match=r"train.rollout must be in \[0, 1\], got 1.5"):
        check_train(TrainConfig(rollout=1.5))
    with pytest.raises(ConfigError, match=r"train.rollout_weight must be > 0, got 0"):
        check_train(TrainConfig(rollout_weight=0))


def test_a_rolled_out_sample_weighs_rollout_weight_measured_ones_in_the_loss():
    module = fit(
        TRAIN, VAL, STATS, TINY, TrainConfig(target="residual", max_epochs=1, batch_size=16), seed=3, progress=False
    )
    imu, past, target = (torch.tensor(TRAIN[k][:6], dtype=torch.float32) for k in ("imu", "dvl_past", "target"))
    rolled = torch.tensor([1.0, 0, 0, 1, 0, 0])
    module.hparams.rollout_weight = 2.0
    weighed = module._loss((imu, past, target, rolled))
    # Weight 2 on rows 0 and 3 is the plain mean over a batch that holds them twice.
    twice = torch.tensor([0, 0, 1, 2, 3, 3, 4, 5])
    plain = module._loss((imu[twice], past[twice], target[twice], torch.zeros(8)))
    torch.testing.assert_close(weighed, plain)
    module.hparams.rollout_weight = 1.0
    assert not torch.isclose(module._loss((imu, past, target, rolled)), weighed)


class StepWeights(L.Callback):
    """Records the weights after every optimiser step."""

    def __init__(self):
        self.steps = []

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx):
        self.steps.append(weights(pl_module).clone())


def test_the_kept_weights_are_the_moving_average_of_every_steps_weights():
    plain, record = TrainConfig(target="residual", max_epochs=2, batch_size=16, ema_decay=0.0), StepWeights()
    trained = fit(TRAIN, VAL, STATS, TINY, plain, seed=4, progress=False, callbacks=[record])
    averaged = fit(TRAIN, VAL, STATS, TINY, replace(plain, ema_decay=0.9), seed=4, progress=False)
    expected = record.steps[0]  # the first step's weights, then 0.9 of the average and 0.1 of each step's
    for step in record.steps[1:]:
        expected = 0.9 * expected + 0.1 * step
    assert len(record.steps) == 2 * -(-len(TRAIN["target"]) // 16)
    assert torch.equal(weights(trained), record.steps[-1])
    torch.testing.assert_close(weights(averaged), expected, rtol=1e-5, atol=1e-6)
    assert (weights(averaged) - weights(trained)).abs().max() > 1e-3  # the average is not the last step
    with pytest.raises(ConfigError, match=r"train.ema_decay must be in \[0, 1\), got 1.0"):
        check_train(replace(plain, ema_decay=1.0))


def test_fresh_noise_redraws_the_fit_samples_past_every_epoch_and_nothing_else():
    module = WindowsDataModule(TRAIN, VAL, 16, seed=5, noise=NoiseConfig())
    module.train_dataloader()
    dvl, imu, target = (module.fit_data.tensors[i].clone() for i in (1, 0, 2))
    draws = []
    for epoch in (0, 1, 0):
        module.redraw(epoch)
        draws.append(module.fit_data.tensors[1].clone())
    assert torch.equal(draws[0], draws[2]) and not torch.equal(draws[0], draws[1])  # a draw of (seed, epoch)
    assert not torch.equal(draws[0], dvl)
    # Measurement noise around the clean vectors: the per-axis spread of least squares from four noisy beams.
    error = (draws[1] - torch.from_numpy(TRAIN["dvl_past_clean"])).numpy().reshape(-1, 3)
    assert 0.07 < error[:, 0].std() < 0.11 and 0.015 < error[:, 2].std() < 0.03
    assert torch.equal(module.fit_data.tensors[0], imu) and torch.equal(module.fit_data.tensors[2], target)
    assert np.array_equal(VAL["dvl_past"], samples([3])["dvl_past"])  # validation keeps the dataset's draw
    assert np.array_equal(TRAIN["dvl_past"], samples([1, 2])["dvl_past"])  # and the caller's arrays stay as they were


def test_checkpoints_of_another_configuration_are_not_resumed(tmp_path):
    cfg = TrainConfig(target="residual", max_epochs=2, batch_size=16, patience=10)
    fit(TRAIN, VAL, STATS, TINY, cfg, seed=3, ckpt_dir=tmp_path, progress=False)
    changed = replace(cfg, lr=3e-3)
    other = fit(TRAIN, VAL, STATS, TINY, changed, seed=3, ckpt_dir=tmp_path, progress=False)
    fresh = fit(TRAIN, VAL, STATS, TINY, changed, seed=3, progress=False)
    assert torch.equal(weights(other), weights(fresh))


@pytest.mark.parametrize("target", ["residual", "ridge", "propagated"])
def test_checkpoint_forecasts_from_raw_arrays(tmp_path, target):
    cfg = TrainConfig(max_epochs=1, batch_size=16, target=target, imu_intervals=4 if target == "propagated" else 2)
    model, stats = (LEVELLED, {**STATS, "axes": AXES}) if target == "propagated" else (TINY, STATS)
    module = fit(TRAIN, VAL, stats, model, cfg, seed=1, ckpt_dir=tmp_path, progress=False)
    loaded = load_module(tmp_path / "best.ckpt")
    np.testing.assert_array_equal(
        forecast(module, VAL["imu"], VAL["dvl_past"]), forecast(loaded, VAL["imu"], VAL["dvl_past"])
    )
    if target == "ridge":  # the solved regression travels in the checkpoint
        assert loaded.ridge_w.abs().sum() > 0 and torch.equal(loaded.ridge_w, module.ridge_w)
    if target == "propagated":  # and so do the axes and the sample period that carry the past vectors
        assert loaded.axes.tolist() == AXES and torch.equal(loaded.carry_w, module.carry_w)


def test_the_ridge_target_starts_from_the_ridge_regression_of_the_fit_samples():
    # lr 0 and the network zeroed: what is left is the regression, solved here again in numpy from its definition.
    cfg = TrainConfig(max_epochs=1, batch_size=16, lr=0.0, target="ridge", imu_intervals=2)
    module = fit(TRAIN, VAL, STATS, TINY, cfg, seed=1, progress=False)
    with torch.no_grad():
        for p in module.net.parameters():
            p.zero_()
    r = TRAIN["target"].astype(np.float64) - TRAIN["dvl_past"].astype(np.float64).mean(axis=1)
    r_mean, r_std = r.mean(axis=0), np.maximum(r.std(axis=0), 1e-6)

    def features(samples):
        x = (samples["imu"][:, :, :6].astype(np.float64) - STATS["imu_mean"][:6]) / STATS["imu_std"][:6]
        v = (samples["dvl_past"].astype(np.float64) - STATS["v_mean"]) / STATS["v_std"]
        means = x.reshape(len(x), 2, x.shape[1] // 2, 6).mean(axis=2).reshape(len(x), -1)
        return np.hstack([means, v.reshape(len(v), -1), np.ones((len(v), 1))])

    x, y = features(TRAIN), (r - r_mean) / r_std
    w = np.linalg.solve(x.T @ x + np.diag([RIDGE_PENALTY] * (x.shape[1] - 1) + [0.0]), x.T @ y)
    expected = VAL["dvl_past"].astype(np.float64).mean(axis=1) + r_mean + features(VAL) @ w * r_std
    out = forecast(module, VAL["imu"], VAL["dvl_past"])
    np.testing.assert_allclose(out, expected, atol=2e-5)
    # and the regression is not the moving average alone: it does move the forecasts
    assert np.abs(out - VAL["dvl_past"].mean(axis=1) - r_mean).max() > 1e-2


def test_the_ridge_target_refuses_a_window_of_partial_intervals():
    with pytest.raises(ConfigError, match="train.target=ridge needs whole DVL intervals: 40 IMU samples in 3"):
        fit(TRAIN, VAL, STATS, TINY, TrainConfig(max_epochs=1, target="ridge", imu_intervals=3), seed=1, progress=False)


def dead_reckoned(imu: np.ndarray, dvl: np.ndarray, axes, per: int, period_s: float) -> np.ndarray:
    """The mean of the past vectors, each carried to t_k on its own samples, from the definition, in float64."""
    imu, dvl = imu.astype(np.float64), dvl.astype(np.float64)
    n, L = dvl.shape[1], imu.shape[1]
    v = dvl.mean(axis=1)
    out = np.zeros((len(dvl), 3))
    for j in range(n):  # oldest first: the vector of epoch k - (n - j), over the newest n - j intervals
        since = slice(L - (n - j) * per, L)
        omega = imu[:, since, 3:6] * np.asarray(axes)
        out += (dvl[:, j] + (imu[:, since, 6:9] - np.cross(omega, v[:, None, :])).sum(axis=1) * period_s) / n
    return out


def test_carry_weights_count_each_sample_for_every_past_vector_at_least_as_old():
    # 4 intervals of 2 samples, 3 vectors: the oldest interval carries none, the newest all three
    np.testing.assert_allclose(
        carry_weights(8, 4, 3, 0.5).numpy(), np.array([0, 0, 1, 1, 2, 2, 3, 3]) * 0.5 / 3, rtol=1e-6
    )


def test_carried_vectors_are_each_past_vector_dead_reckoned_to_the_target_epoch():
    rng = np.random.default_rng(0)
    imu, dvl = rng.normal(size=(5, 12, 9)), rng.normal(size=(5, 3, 3))
    out = carried(
        torch.tensor(imu, dtype=torch.float32),
        torch.tensor(dvl, dtype=torch.float32),
        torch.tensor(AXES),
        carry_weights(12, 4, 3, 0.1),
    )
    np.testing.assert_allclose(out.numpy(), dead_reckoned(imu, dvl, AXES, 3, 0.1), atol=1e-5)


def test_carried_vectors_hold_a_steady_turn_and_follow_a_steady_acceleration():
    # A steady turn: the body-frame velocity does not change, so a = omega x v. The gyro is written in the IMU's
    # axes, whose y is mirrored: read without the signs, the transport term would be wrong on x and z.
    omega, v = np.array([0.05, 0.1, -0.2]), np.array([1.5, 0.8, 0.05])
    imu = np.zeros((1, 12, 9))
    imu[:, :, 3:6], imu[:, :, 6:9] = omega * AXES, np.cross(omega, v)
    dvl = np.tile(v, (1, 3, 1))
    weights = carry_weights(12, 4, 3, 0.25)
    turn = carried(
        torch.tensor(imu, dtype=torch.float32), torch.tensor(dvl, dtype=torch.float32), torch.tensor(AXES), weights
    )
    np.testing.assert_allclose(turn.numpy()[0], v, atol=1e-6)
    unsigned = carried(
        torch.tensor(imu, dtype=torch.float32), torch.tensor(dvl, dtype=torch.float32), torch.ones(3), weights
    )
    assert np.abs(unsigned.numpy()[0] - v)[[0, 2]].min() > 0.01
    # No turn, 0.2 m/s^2 along track, intervals of 0.75 s: the vectors of k-3, k-2, k-1 all reach v_k.
    imu = np.zeros((1, 12, 9))
    imu[:, :, 6] = 0.2
    dvl = np.array([[[1.0, 0, 0], [1.15, 0, 0], [1.3, 0, 0]]])
    out = carried(
        torch.tensor(imu, dtype=torch.float32), torch.tensor(dvl, dtype=torch.float32), torch.tensor(AXES), weights
    )
    np.testing.assert_allclose(out.numpy()[0], [1.45, 0, 0], atol=1e-6)


def test_carry_share_finds_how_far_from_the_mean_the_target_lies():
    rng = np.random.default_rng(3)
    mean, carried_v = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    target = mean + 0.7 * (carried_v - mean) + rng.normal(scale=0.01, size=(400, 3))
    assert carry_share(target, mean, carried_v) == pytest.approx(0.7, abs=0.005)
    assert carry_share(carried_v, mean, carried_v) == pytest.approx(1.0)
    assert carry_share(mean, mean, carried_v) == pytest.approx(0.0)


@pytest.mark.parametrize("target", ["propagated", "blended"])
def test_the_dead_reckoned_targets_start_from_the_carried_vectors(target):
    cfg = TrainConfig(max_epochs=1, batch_size=16, lr=0.0, target=target)
    per = TRAIN["imu"].shape[1] // cfg.imu_intervals
    period_s = float(np.median(TRAIN["dt_s"])) / per

    def reference(samples, share):  # the numpy definition: share of the way from the mean to the carried vectors
        mean = samples["dvl_past"].astype(np.float64).mean(axis=1)
        return mean + share * (dead_reckoned(samples["imu"], samples["dvl_past"], AXES, per, period_s) - mean)

    # Velocities that lie 0.6 of the way, give or take 1 cm/s: the blend must find it.
    noise = np.random.default_rng(4).normal(scale=0.01, size=TRAIN["target"].shape)
    train = {**TRAIN, "target": (reference(TRAIN, 0.6) + noise).astype(np.float32)}
    module = fit(train, VAL, {**STATS, "axes": AXES}, LEVELLED, cfg, seed=1, progress=False)
    with torch.no_grad():
        for p in module.net.parameters():
            p.zero_()
    share = 1.0
    if target == "blended":  # least squares over the fit samples, from the definition
        mean = train["dvl_past"].astype(np.float64).mean(axis=1)
        step, wanted = reference(train, 1.0) - mean, train["target"] - mean
        share = float((step * wanted).sum() / (step * step).sum())
        assert float(module.carry_share) == pytest.approx(share, abs=1e-5) and 0.55 < share < 0.65
    r_mean = (train["target"] - reference(train, share)).mean(axis=0)
    out = forecast(module, VAL["imu"], VAL["dvl_past"])
    np.testing.assert_allclose(out, reference(VAL, share) + r_mean, atol=2e-5)
    assert np.abs(out - VAL["dvl_past"].mean(axis=1) - r_mean).max() > 1e-2  # not the moving average
    if target == "blended":
        assert np.abs(out - reference(VAL, 1.0) - r_mean).max() > 1e-3  # nor the carried vectors


@pytest.mark.parametrize(
    ("model", "stats", "intervals", "message"),
    [
        (TINY, {**STATS, "axes": AXES}, 4, "needs model.levelled"),
        (LEVELLED, STATS, 4, r"needs the IMU axes' signs.*dvc repro split"),
        (LEVELLED, {**STATS, "axes": AXES}, 2, "at least one per past vector: 40 IMU samples in train.imu_intervals=2"),
    ],
)
def test_the_propagated_target_refuses_what_cannot_carry_the_past_vectors(model, stats, intervals, message):
    cfg = TrainConfig(max_epochs=1, target="propagated", imu_intervals=intervals)
    with pytest.raises(ConfigError, match=message):
        fit(TRAIN, VAL, stats, model, cfg, seed=1, progress=False)


def test_residual_target_starts_from_the_moving_average():
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, lr=0.0)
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
        TrainConfig(target="residual", max_epochs=1, batch_size=16, threads=1),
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
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, lr=3e-3, threads=1)
    cfg = replace(cfg, optimizer="adam", weight_decay=0.0, schedule="constant")
    module = fit(TRAIN, VAL, STATS, TINY, cfg, seed=0, progress=False)
    (adam,) = module.trainer.optimizers
    assert type(adam) is torch.optim.Adam and adam.defaults["fused"] is True
    assert adam.param_groups[0]["lr"] == 3e-3 and adam.defaults["weight_decay"] == 0.0


def test_one_cycle_adamw_peaks_at_the_configured_rate_and_ends_near_zero():
    cfg = TrainConfig(target="residual", max_epochs=3, batch_size=16, patience=10, lr=3e-3, threads=1)
    cfg = replace(cfg, optimizer="adamw", weight_decay=0.02, schedule="onecycle")
    module = fit(TRAIN, VAL, STATS, TINY, cfg, seed=0, progress=False)
    (adamw,) = module.trainer.optimizers
    assert isinstance(adamw, torch.optim.AdamW) and adamw.defaults["fused"] is True
    assert adamw.param_groups[0]["max_lr"] == 3e-3 and adamw.defaults["weight_decay"] == 0.02
    assert adamw.param_groups[0]["lr"] < 3e-4  # annealed by the end of the last epoch


def test_integral_channels_are_the_increments_to_the_target_epoch_and_normalised_on_the_fit_samples():
    imu = torch.arange(12.0).reshape(1, 4, 3)  # 4 samples of 3 channels
    out = integrals(imu)
    np.testing.assert_array_equal(out[0, :, 0].numpy(), [3 + 6 + 9, 6 + 9, 9, 0])  # what comes after each
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, threads=1)
    module = fit(
        TRAIN,
        VAL,
        STATS,
        ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=True, rotation=False, levelled=False),
        cfg,
        seed=0,
        progress=False,
    )
    assert module.imu_mean.shape == (12,) and module.net.imu_branch.embed.conv.in_channels == 12
    values = integrals(torch.from_numpy(TRAIN["imu"][:, :, :6])).double()
    np.testing.assert_allclose(module.imu_mean[6:].numpy(), values.mean(dim=(0, 1)).numpy(), rtol=1e-5)
    assert forecast(module, VAL["imu"], VAL["dvl_past"]).shape == (len(VAL["target"]), 3)


def test_rotation_terms_are_each_gyro_axis_times_each_axis_of_the_mean_past_vector():
    imu = torch.zeros(1, 2, 6)
    imu[0, :, 5] = torch.tensor([0.1, -0.2])  # yaw rate r [rad/s]
    imu[0, 1, 3] = 0.5  # roll rate p, second sample only
    dvl = torch.tensor([[[2.0, 0.3, 0.0], [2.0, 0.1, 0.0], [2.0, 0.2, 0.03]]])  # mean (2, 0.2, 0.01)
    out = rotation_terms(imu, dvl)
    assert out.shape == (1, 2, 9)
    np.testing.assert_allclose(out[0, :, 7].numpy(), [0.1 * 0.2, -0.2 * 0.2], rtol=1e-6)  # r * v_y: dv_x/dt's term
    np.testing.assert_allclose(out[0, :, 6].numpy(), [0.1 * 2.0, -0.2 * 2.0], rtol=1e-6)  # r * v_x: dv_y/dt's
    np.testing.assert_allclose(out[0, 1, 0:3].numpy(), [0.5 * 2.0, 0.5 * 0.2, 0.5 * 0.01], rtol=1e-6)  # p * v
    assert out[0, 0, 0:6].abs().max() == 0  # no roll or pitch rate, no such terms
    both = input_channels(imu, dvl, ModelConfig(integrals=True, rotation=True, levelled=False))
    assert both.shape == (1, 2, 30)  # 6 raw, 9 products, then the integrals of all 15
    np.testing.assert_array_equal(both[..., 6:15].numpy(), out.numpy())
    np.testing.assert_array_equal(both[..., 15:].numpy(), integrals(both[..., :15]).numpy())


def test_added_channels_are_normalised_by_their_spread_over_every_fit_sample_chunk_after_chunk():
    rng = np.random.default_rng(0)
    imu = rng.normal(size=(1100, 5, 6)).astype(np.float32)  # more samples than one chunk of 512
    dvl = (rng.normal(size=(1100, 3, 3)) + [2.0, 0.0, 0.0]).astype(np.float32)
    model = ModelConfig(integrals=True, rotation=True, levelled=False)
    stats = channel_stats(imu, dvl, model, {"imu_mean": [9.0] * 6, "imu_std": [3.0] * 6})
    values = input_channels(torch.from_numpy(imu), torch.from_numpy(dvl), model).double().numpy()[:, :, 6:]
    assert stats["imu_mean"][:6] == [9.0] * 6 and stats["imu_std"][:6] == [3.0] * 6  # the split's raw channels
    np.testing.assert_allclose(stats["imu_mean"][6:], values.mean(axis=(0, 1)), rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(stats["imu_std"][6:], values.std(axis=(0, 1)), rtol=1e-9)


def test_a_checkpoint_older_than_the_rotation_key_loads_without_rotation_channels(tmp_path):
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, threads=1, ema_decay=0.0)
    model = ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=True, rotation=False, levelled=False)
    module = fit(TRAIN, VAL, STATS, model, cfg, seed=0, ckpt_dir=tmp_path, progress=False)
    checkpoint = torch.load(tmp_path / "best.ckpt", weights_only=True)
    del checkpoint["hyper_parameters"]["model"]["rotation"]  # as written before the keys existed
    del checkpoint["hyper_parameters"]["model"]["levelled"]
    torch.save(checkpoint, tmp_path / "old.ckpt")
    old = load_module(tmp_path / "old.ckpt")
    assert old.cfg.rotation is False and old.cfg.levelled is False and old.net.imu_branch.embed.conv.in_channels == 12
    np.testing.assert_array_equal(
        forecast(old, VAL["imu"], VAL["dvl_past"]), forecast(module, VAL["imu"], VAL["dvl_past"])
    )


def test_the_levelled_acceleration_is_an_input_with_model_levelled_and_ignored_without():
    imu, dvl = torch.from_numpy(TRAIN["imu"][:4]), torch.from_numpy(TRAIN["dvl_past"][:4])
    assert imu.shape[2] == 9  # the dataset's: acc, gyro, levelled acceleration
    plain = ModelConfig(integrals=True, rotation=False, levelled=False)
    changed = imu.clone()
    changed[..., 6:] += 1.0
    assert torch.equal(input_channels(changed, dvl, plain), input_channels(imu, dvl, plain))
    out = input_channels(imu, dvl, replace(plain, levelled=True))
    assert out.shape[2] == 18  # 9 taken, then their integrals
    np.testing.assert_array_equal(out[..., :9].numpy(), imu.numpy())
    np.testing.assert_array_equal(out[..., 9:].numpy(), integrals(imu).numpy())
    with pytest.raises(ValueError, match="needs 9: acc, gyro and the levelled acceleration"):
        input_channels(imu[..., :6], dvl, replace(plain, levelled=True))
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, threads=1)
    model = ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=True, rotation=True, levelled=True)
    module = fit(TRAIN, VAL, STATS, model, cfg, seed=0, progress=False)
    assert module.imu_mean.shape == (36,) and module.net.imu_branch.embed.conv.in_channels == 36
    np.testing.assert_allclose(module.imu_mean[6:9].numpy(), STATS["imu_mean"][6:9], rtol=1e-6)  # the split's
    assert np.isfinite(forecast(module, VAL["imu"], VAL["dvl_past"])).all()


def test_rotation_channels_train_and_forecast():
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, threads=1)
    model = ModelConfig(gamma=1, D=8, h=2, ffe=16, b=1, k=1, integrals=False, rotation=True, levelled=False)
    module = fit(TRAIN, VAL, STATS, model, cfg, seed=0, progress=False)
    assert module.imu_mean.shape == (15,) and module.net.imu_branch.embed.conv.in_channels == 15
    assert np.isfinite(forecast(module, VAL["imu"], VAL["dvl_past"])).all()


def test_validation_under_several_noise_draws_keeps_the_datasets_draw_first(monkeypatch):
    import stbeamsnet.model.training as training

    seen = {}
    real = training.WindowsDataModule

    def spy(train, val, *args, **kwargs):
        seen["val"] = val
        return real(train, val, *args, **kwargs)

    monkeypatch.setattr(training, "WindowsDataModule", spy)
    cfg = TrainConfig(target="residual", max_epochs=1, batch_size=16, threads=1, val_draws=3)
    fit(TRAIN, VAL, STATS, TINY, cfg, seed=0, progress=False, noise=NoiseConfig())
    n = len(VAL["target"])
    assert len(seen["val"]["target"]) == 3 * n
    np.testing.assert_array_equal(seen["val"]["dvl_past"][:n], VAL["dvl_past"])
    assert not np.allclose(seen["val"]["dvl_past"][n : 2 * n], VAL["dvl_past"])
    np.testing.assert_array_equal(seen["val"]["target"][2 * n :], VAL["target"])  # the truth stays the truth


def test_only_the_seeds_that_train_export_names_write_the_onboard_model():
    cfg = TrainConfig(seeds=(7, 42, 43))
    assert [exports(cfg, s) for s in (7, 42, 43)] == [True, False, False]  # the first listed, not the smallest
    assert [exports(replace(cfg, export="every"), s) for s in (7, 42, 43)] == [True, True, True]
    assert [exports(replace(cfg, export="none"), s) for s in (7, 42, 43)] == [False, False, False]
