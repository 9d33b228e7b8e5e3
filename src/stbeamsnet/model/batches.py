"""What each training epoch feeds the network: shuffled batches of the fit samples, their past vectors
drawn afresh from the noise model, and a share of them replaced by the model's own recursive forecasts.

`training.fit` builds a WindowsDataModule and the FreshNoise callback that sets every epoch's past vectors.
"""

from __future__ import annotations

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler, TensorDataset

from stbeamsnet.data.beams import NoiseConfig, redraw_past
from stbeamsnet.recursion import outage_steps, recursion


def _tensors(samples: dict[str, np.ndarray]) -> TensorDataset:
    """imu, dvl_past, target, and whether the past vectors are the model's own forecasts (none are yet)."""
    # Copies, never views: the fresh noise draws overwrite the past vectors in place, not the caller's arrays.
    tensors = [torch.tensor(samples[k], dtype=torch.float32) for k in ("imu", "dvl_past", "target")]
    return TensorDataset(*tensors, torch.zeros(len(tensors[0])))


class EpochShuffle(Sampler):
    """A permutation drawn from (seed, epoch) alone, so a run resumed at epoch e shuffles as an unbroken one."""

    def __init__(self, n: int, seed: int):
        self.n, self.seed, self.epoch = n, seed, 0

    def set_epoch(self, epoch: int) -> None:  # called by Lightning before every epoch
        self.epoch = epoch

    def __iter__(self):
        generator = torch.Generator().manual_seed(self.seed * 100_003 + self.epoch)
        return iter(torch.randperm(self.n, generator=generator).tolist())

    def __len__(self) -> int:
        return self.n


def rolled_out(
    module: L.LightningModule,
    samples: dict[str, np.ndarray],
    past: np.ndarray,
    share: float,
    length: int,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """Return `past` with a `share` of its rows replaced by the past vectors of the module's recursive forecast,
    and which rows those are (1, else 0).

    Outages of `length` epochs tile each run of consecutive fit epochs from a random phase. A sample j > 0
    steps into one gets the measured vectors from before the outage followed by the module's own forecasts of
    the steps before it, as the horizon evaluation feeds it; the targets stay the measured truth.
    """
    position = outage_steps(samples["mission"], samples["epoch"])
    step = np.minimum((position + int(rng.integers(length))) % length, position)
    chosen = (rng.random(len(step)) < share) & (step > 0)

    def own(batch):  # on the device the module trains on
        imu, past = (torch.from_numpy(np.asarray(batch[k], np.float32)).to(module.device) for k in ("imu", "dvl_past"))
        return module(imu, past).double().cpu().numpy()

    training = module.training
    module.eval()
    with torch.no_grad():
        history = recursion(own, samples["imu"], past, step)[1]
    module.train(training)
    return np.where(chosen[:, None, None], history, past).astype(np.float32), chosen.astype(np.float32)


class WindowsDataModule(L.LightningDataModule):
    """Shuffled batches of the fit samples, ordered batches of the validation samples.

    With `noise`, the fit samples' past vectors are drawn afresh from their clean versions before every
    epoch, from (seed, epoch) alone: the noise model is known, and one fixed draw lets the network learn
    that draw instead of the noise. With `rollout` > 0, from the second epoch on that share of them are then
    the model's own recursive forecasts over outages of `rollout_s` epochs (`rolled_out`): in a long outage
    the network is fed its forecasts, smoother than measurements and wrong in their own way, and trained on
    measured ones alone it integrates the IMU's error on them.
    """

    def __init__(
        self,
        train: dict[str, np.ndarray],
        val: dict[str, np.ndarray],
        batch_size: int,
        seed: int,
        noise: NoiseConfig | None = None,
        rollout: float = 0.0,
        rollout_s: int = 30,
    ):
        super().__init__()
        self.train, self.val, self.batch_size, self.seed, self.noise = train, val, batch_size, seed, noise
        self.rollout, self.rollout_s = rollout, rollout_s
        self.fit_data = None

    def train_dataloader(self):
        self.fit_data = _tensors(self.train)
        return DataLoader(
            self.fit_data, batch_size=self.batch_size, sampler=EpochShuffle(len(self.fit_data), self.seed)
        )

    def val_dataloader(self):
        return DataLoader(_tensors(self.val), batch_size=1024)

    def redraw(self, epoch: int, module: L.LightningModule | None = None) -> None:
        """Set the fit samples' past vectors to those of `epoch` (in place: the loader holds the tensor): the
        epoch's noise draw, then from epoch 1 on the rollouts of `module`."""
        rolls = self.rollout > 0 and module is not None and epoch > 0
        if self.fit_data is None or (self.noise is None and not rolls):
            return
        past, rolled = self.train["dvl_past"], np.zeros(len(self.fit_data), np.float32)
        if self.noise is not None:
            rng = np.random.default_rng([self.seed, epoch, 1])
            past = redraw_past(self.train["dvl_past_clean"], self.noise, rng)
        if rolls:
            rng = np.random.default_rng([self.seed, epoch, 3])
            past, rolled = rolled_out(module, self.train, past, self.rollout, self.rollout_s, rng)
        self.fit_data.tensors[1].copy_(torch.from_numpy(np.asarray(past, dtype=np.float32)))
        self.fit_data.tensors[3].copy_(torch.from_numpy(rolled))


class FreshNoise(L.Callback):
    """Sets the fit samples' past vectors of every epoch at its start (WindowsDataModule.redraw)."""

    def on_train_epoch_start(self, trainer, pl_module):
        trainer.datamodule.redraw(trainer.current_epoch, pl_module)
