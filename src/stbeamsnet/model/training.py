"""Lightning training of ST-BeamsNet on one fold: the one `fit` used by the train stage, sweeps and tuning.

Normalisation lives in the LightningModule (buffers fitted on the fold's fit missions), so a
checkpoint forecasts from raw IMU and DVL arrays. The network predicts the *residual* of the target
with respect to the moving average of its n past vectors, normalised by that residual's spread on the
fit missions (`target: residual`); the paper does not say what it regresses, and the residual keeps
the loss on the scale of what is actually unknown (see README, "Choices the paper leaves open").
`target: ridge` also takes off that residual a ridge regression on the network's own inputs (the interval means
of every IMU channel and the past vectors), solved in closed form on the fit samples before the first step; a
linear model extrapolates without bound, so it is an option, not the configured target (docs/verdict.md, "A linear
part in closed form").
`target: propagated` takes the residual from the past vectors dead-reckoned to t_k instead of their mean, each
carried by the levelled acceleration less the transport term omega x v (reckoning.py; docs/verdict.md, "Dead
reckoning from the past vectors"). `target: blended`, the configured one, takes it from the share of the way from
their mean to the carried vectors that least squares on the fit samples chooses.
"""

from __future__ import annotations

import hashlib
import json
import warnings
from dataclasses import asdict, replace
from pathlib import Path

import lightning as L
import numpy as np
import torch

from stbeamsnet.data.beams import NoiseConfig, redraw_past
from stbeamsnet.data.samples import concat, mirrored
from stbeamsnet.errors import ConfigError
from stbeamsnet.io import digest
from stbeamsnet.model.batches import FreshNoise, WindowsDataModule
from stbeamsnet.model.checkpoints import forget_other_runs, intact
from stbeamsnet.model.network import ModelConfig, STBeamsNet, input_channels, n_input_channels, raw_channels
from stbeamsnet.model.reckoning import CARRIED, blended, carried, carry_weights, reference_stats
from stbeamsnet.model.settings import FUSED, TrainConfig

# Lightning's advice that does not apply here: the fingerprint lives beside the checkpoints, few samples, few batches.
warnings.filterwarnings("ignore", message=r".*exists and is not empty.*")
warnings.filterwarnings("ignore", message=r".*smaller than the logging interval.*")
warnings.filterwarnings("ignore", message=r".*LeafSpec.*")


def channel_stats(imu: np.ndarray, dvl_past: np.ndarray, model: ModelConfig, stats: dict) -> dict[str, list[float]]:
    """Return imu_mean and imu_std (C,) of input_channels: the given ones of the raw channels the model takes, then
    those of the added channels (rotation terms, integrals), each normalised by its own spread on the given samples."""
    raw = raw_channels(model)
    total, total_sq, count = 0.0, 0.0, 0
    for i in range(0, len(imu), 512):  # in chunks: 30 channels of every fit sample in float64 would be 0.3 GB
        values = input_channels(
            torch.from_numpy(np.ascontiguousarray(imu[i : i + 512], dtype=np.float32)),
            torch.from_numpy(np.ascontiguousarray(dvl_past[i : i + 512], dtype=np.float32)),
            model,
        )[:, :, raw:].double()
        total, total_sq = total + values.sum(dim=(0, 1)), total_sq + (values**2).sum(dim=(0, 1))
        count += values.shape[0] * values.shape[1]
    mean = (total / count).numpy()
    std = np.maximum(np.sqrt(np.maximum((total_sq / count).numpy() - mean**2, 0.0)), 1e-6)
    return {
        "imu_mean": [*stats["imu_mean"][:raw], *mean.tolist()],
        "imu_std": [*stats["imu_std"][:raw], *std.tolist()],
    }


TARGETS = ("residual", "ridge", *CARRIED, "velocity")
# A mild ridge penalty on features of unit scale, against ~2,000 to 3,000 fit samples: near least squares, but the
# normal equations stay solvable where features are collinear or outnumber the fit samples. Chosen on each fold's
# validation samples from 1 to 1e5 instead, or with the regression clipped to its range on the fit samples, it did
# no better on the real logs (docs/verdict.md).
RIDGE_PENALTY = 10.0


def ridge_features(imu: torch.Tensor, dvl: torch.Tensor, intervals: int) -> torch.Tensor:
    """Return (B, intervals * C + 3 n) features of the normalised inputs: each IMU channel's mean over each DVL
    interval of the window (the increments a DVL-rate filter integrates), then the past vectors."""
    B, L, C = imu.shape
    return torch.cat([imu.reshape(B, intervals, L // intervals, C).mean(dim=2).flatten(1), dvl.flatten(1)], dim=1)


class StepEMA(L.pytorch.callbacks.WeightAveraging):
    """The weights' exponential moving average, updated every step in one foreach kernel (AveragedModel's
    multi_avg_fn); Lightning's EMAWeightAveraging loops over the tensors in Python: 1.6 s of a configured run's 26.5 s
    of fitting (cProfile, one thread)."""

    def __init__(self, decay: float):
        super().__init__(use_buffers=True, multi_avg_fn=torch.optim.swa_utils.get_ema_multi_avg_fn(decay))

    def should_update(self, step_idx: int | None = None, epoch_idx: int | None = None) -> bool:
        return step_idx is not None


class ForecastModule(L.LightningModule):
    """ST-BeamsNet with its normalisation, MSE loss, Adam or AdamW and a learning-rate schedule."""

    def __init__(
        self,
        model: dict,
        stats: dict,
        imu_len: int,
        dvl_len: int,
        lr: float = 1e-3,
        target: str = "residual",
        optimizer: str = "adam",
        weight_decay: float = 0.0,
        schedule: str = "constant",
        rollout_weight: float = 1.0,
        imu_intervals: int = 1,
    ):
        super().__init__()
        self.save_hyperparameters()
        if target not in TARGETS:
            raise ConfigError(f"train.target must be one of {', '.join(TARGETS)}, got {target!r}")
        # A checkpoint older than a key had none of what it adds.
        self.cfg = cfg = ModelConfig(**{"rotation": False, "levelled": False, **model})
        self.net = STBeamsNet(cfg, imu_len=imu_len, imu_channels=n_input_channels(cfg), dvl_len=dvl_len, dvl_channels=3)
        for name in ("imu_mean", "imu_std", "v_mean", "v_std", "r_mean", "r_std"):
            self.register_buffer(name, torch.tensor(stats[name], dtype=torch.float32))
        if target == "ridge" and imu_len % imu_intervals:
            raise ConfigError(f"train.target=ridge needs whole DVL intervals: {imu_len} IMU samples in {imu_intervals}")
        if target == "ridge":  # solved by fit_ridge; zeros until then (and a checkpoint brings its own)
            n = imu_intervals * n_input_channels(cfg) + 3 * dvl_len
            self.register_buffer("ridge_w", torch.zeros(n, 3))
            self.register_buffer("ridge_b", torch.zeros(3))
        if target in CARRIED:
            self.register_buffer("axes", torch.tensor(stats["axes"], dtype=torch.float32))
            self.register_buffer("carry_w", carry_weights(imu_len, imu_intervals, dvl_len, stats["imu_period_s"]))
        if target == "blended":
            self.register_buffer("carry_share", torch.tensor(stats["carry_share"], dtype=torch.float32))

    def _inputs(self, imu, dvl):
        return (input_channels(imu, dvl, self.cfg) - self.imu_mean) / self.imu_std, (dvl - self.v_mean) / self.v_std

    def _reference(self, imu, dvl):
        """Return what the residual is taken from (B, 3): the past vectors carried to t_k, their mean, or (blended) the
        carry_share of the way from the mean to the carried vectors."""
        if self.hparams.target == "propagated":
            return carried(imu, dvl, self.axes, self.carry_w)
        if self.hparams.target == "blended":
            return blended(imu, dvl, self.axes, self.carry_w, self.carry_share)
        return dvl.mean(dim=1)

    def _scaled_target(self, target, imu, dvl):
        if self.hparams.target == "velocity":
            return (target - self.v_mean) / self.v_std
        return (target - self._reference(imu, dvl) - self.r_mean) / self.r_std

    def _scaled(self, imu, dvl):
        """Return the forecast (B, 3) in the units of _scaled_target: the network's, plus the ridge regression's."""
        x_imu, x_dvl = self._inputs(imu, dvl)
        out = self.net(x_imu, x_dvl)
        if self.hparams.target == "ridge":
            out = out + ridge_features(x_imu, x_dvl, self.hparams.imu_intervals) @ self.ridge_w + self.ridge_b
        return out

    def forward(self, imu, dvl):
        """Return the forecast velocity (B, 3) in m/s from raw IMU (B, L, 6) and DVL (B, n, 3)."""
        out = self._scaled(imu, dvl)
        if self.hparams.target == "velocity":
            return self.v_mean + out * self.v_std
        return self._reference(imu, dvl) + self.r_mean + out * self.r_std

    @torch.no_grad()
    def fit_ridge(self, imu: np.ndarray, dvl_past: np.ndarray, target: np.ndarray) -> None:
        """Solve the ridge regression of the scaled target on ridge_features over the given (fit) samples, in
        float64 normal equations; the intercept is not penalised."""
        gram, cross = 0.0, 0.0
        for i in range(0, len(imu), 512):
            imu_t, dvl_t = (torch.from_numpy(np.ascontiguousarray(a[i : i + 512], np.float32)) for a in (imu, dvl_past))
            x = ridge_features(*self._inputs(imu_t, dvl_t), self.hparams.imu_intervals).double()
            x = torch.cat([x, torch.ones(len(x), 1, dtype=x.dtype)], dim=1)
            y = self._scaled_target(torch.from_numpy(np.asarray(target[i : i + 512], np.float32)), imu_t, dvl_t)
            y = y.double()
            gram, cross = gram + x.T @ x, cross + x.T @ y
        penalty = torch.full((gram.shape[0],), RIDGE_PENALTY, dtype=gram.dtype)
        penalty[-1] = 0.0
        solution = torch.linalg.solve(gram + torch.diag(penalty), cross)
        self.ridge_w.copy_(solution[:-1].float())
        self.ridge_b.copy_(solution[-1].float())

    def _loss(self, batch):
        imu, dvl, target, rolled = batch
        out, scaled = self._scaled(imu, dvl), self._scaled_target(target, imu, dvl)
        # The plain mean wherever no weight applies: the paper setup, which inherits train.rollout_weight but has no
        # rollouts, and every validation batch keep their numbers bit for bit.
        if self.hparams.rollout_weight == 1 or not bool(rolled.any()):
            return torch.nn.functional.mse_loss(out, scaled)
        # A rolled-out sample's target, the truth less the mean of drifted forecasts, is several measured ones'.
        weight = torch.where(rolled > 0, self.hparams.rollout_weight, 1.0)[:, None]
        return (weight * (out - scaled) ** 2).sum() / (3 * weight.sum())

    def training_step(self, batch, batch_idx):
        loss = self._loss(batch)
        self.log("train_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch[0]))
        return loss

    def validation_step(self, batch, batch_idx):
        loss = self._loss(batch)
        self.log("val_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch[0]))

    def configure_optimizers(self):
        hp = self.hparams
        kind = torch.optim.AdamW if hp.optimizer == "adamw" else torch.optim.Adam
        optimizer = kind(self.parameters(), lr=hp.lr, weight_decay=hp.weight_decay, fused=FUSED)
        if hp.schedule == "onecycle":  # warm up, then anneal, over every step the trainer will take
            steps = int(self.trainer.estimated_stepping_batches)
            scheduler = torch.optim.lr_scheduler.OneCycleLR(optimizer, max_lr=hp.lr, total_steps=steps)
            return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "step"}}
        if hp.schedule == "cosine":
            scheduler = torch.optim.lr_scheduler.CosineAnnealingLR(optimizer, T_max=self.trainer.max_epochs)
            return {"optimizer": optimizer, "lr_scheduler": {"scheduler": scheduler, "interval": "epoch"}}
        return optimizer


def fit(
    train: dict[str, np.ndarray],
    val: dict[str, np.ndarray],
    stats: dict,
    model: ModelConfig,
    cfg: TrainConfig,
    seed: int,
    ckpt_dir: Path | None = None,
    callbacks=(),
    logger=False,
    max_epochs: int | None = None,
    progress: bool = True,
    noise: NoiseConfig | None = None,
) -> ForecastModule:
    """Return the module trained on `train`, early-stopped on `val`, with its best weights loaded.

    With `ckpt_dir`, `last.ckpt` there is rewritten every epoch and `best.ckpt` holds the best
    validation loss; with `cfg.resume` an existing `last.ckpt` is continued rather than restarted.
    With `cfg.fresh_noise`, `noise` (the unit under test) redraws the fit samples' past vectors every epoch;
    with `cfg.rollout`, a share of them are the model's own recursive forecasts from the second epoch on.
    """
    torch.set_num_threads(cfg.threads)
    L.seed_everything(seed, workers=True, verbose=False)
    if cfg.mirror:  # port and starboard turns are the same physics: twice the motions to learn from
        train = concat([train, mirrored(train)])
    if cfg.val_draws > 1 and noise is not None:  # one draw's validation loss jumps from epoch to epoch
        val = concat(
            [val]
            + [
                {**val, "dvl_past": redraw_past(val["dvl_past_clean"], noise, np.random.default_rng([seed, d, 2]))}
                for d in range(1, cfg.val_draws)
            ]
        )
    stats = reference_stats(train, stats, model, cfg.target, cfg.imu_intervals)
    # The raw channels the model takes keep the split's statistics; the added ones get their own spread on the fit
    # samples.
    stats = {**stats, **channel_stats(train["imu"], train["dvl_past"], model, stats)}
    module = ForecastModule(
        asdict(model),
        stats,
        imu_len=train["imu"].shape[1],
        dvl_len=train["dvl_past"].shape[1],
        lr=cfg.lr,
        target=cfg.target,
        optimizer=cfg.optimizer,
        weight_decay=cfg.weight_decay,
        schedule=cfg.schedule,
        rollout_weight=cfg.rollout_weight,
        imu_intervals=cfg.imu_intervals,
    )
    if cfg.target == "ridge":
        module.fit_ridge(train["imu"], train["dvl_past"], train["target"])
    stop = L.pytorch.callbacks.EarlyStopping(monitor="val_loss", patience=cfg.patience, mode="min")
    redraws = noise if cfg.fresh_noise else None
    all_callbacks = [stop, *([FreshNoise()] if redraws is not None or cfg.rollout > 0 else []), *callbacks]
    if cfg.ema_decay > 0:  # the average of the last steps' weights: less of one seed's luck in the kept model
        all_callbacks.append(StepEMA(cfg.ema_decay))
    resume_from = None
    if ckpt_dir is not None:
        ckpt_dir = Path(ckpt_dir)
        key = fingerprint(train, val, model, cfg, seed, redraws)
        forget_other_runs(ckpt_dir, key)
        best = L.pytorch.callbacks.ModelCheckpoint(
            dirpath=ckpt_dir,
            filename="best",
            monitor="val_loss",
            mode="min",
            save_last=True,
            enable_version_counter=False,
        )
        all_callbacks.append(best)
        if cfg.resume and (ckpt_dir / "last.ckpt").exists() and intact(ckpt_dir, key):
            resume_from = str(ckpt_dir / "last.ckpt")
    trainer = L.Trainer(
        max_epochs=max_epochs or cfg.max_epochs,
        accelerator="auto",
        devices=1,
        deterministic=True,
        callbacks=all_callbacks,
        logger=logger,
        enable_checkpointing=ckpt_dir is not None,
        enable_progress_bar=progress,
        enable_model_summary=False,
        num_sanity_val_steps=0,
        log_every_n_steps=1,
    )
    data = WindowsDataModule(train, val, cfg.batch_size, seed, redraws, cfg.rollout, cfg.rollout_s)
    trainer.fit(module, data, ckpt_path=resume_from)
    if ckpt_dir is not None and (ckpt_dir / "best.ckpt").exists():
        module = load_module(ckpt_dir / "best.ckpt")
    return module.cpu().eval()


def fingerprint(
    train: dict, val: dict, model: ModelConfig, cfg: TrainConfig, seed: int, noise: NoiseConfig | None = None
) -> str:
    """Return a hash of everything that determines a training run (not threads, resume, fold, seed list or setup)."""
    run = [
        asdict(model),
        asdict(replace(cfg, threads=0, jobs=0, resume=False, fold="", seeds=(), setup="")),
        seed,
        FUSED,
        digest(train),
        digest(val),
        asdict(noise) if noise is not None else None,
    ]
    return hashlib.sha256(json.dumps(run, sort_keys=True).encode()).hexdigest()


def load_module(path: Path) -> ForecastModule:
    """Return the ForecastModule of a checkpoint, loaded with weights_only=True."""
    return ForecastModule.load_from_checkpoint(str(path), map_location="cpu", weights_only=True)


@torch.inference_mode()
def forecast(module: ForecastModule, imu: np.ndarray, dvl_past: np.ndarray, batch_size: int = 1024) -> np.ndarray:
    """Return forecasts (N, 3) in m/s for raw IMU windows (N, L, 6) and past DVL vectors (N, n, 3)."""
    module = module.cpu().eval()
    out = [
        module(
            torch.from_numpy(np.ascontiguousarray(imu[i : i + batch_size], dtype=np.float32)),
            torch.from_numpy(np.ascontiguousarray(dvl_past[i : i + batch_size], dtype=np.float32)),
        )
        for i in range(0, len(imu), batch_size)
    ]
    return torch.cat(out).numpy().astype(np.float64) if out else np.zeros((0, 3))
