"""Lightning training of ST-BeamsNet on one fold: the one `fit` used by the train stage, sweeps and tuning.

Normalisation lives in the LightningModule (buffers fitted on the fold's fit missions), so a
checkpoint forecasts from raw IMU and DVL arrays. The network predicts the *residual* of the target
with respect to the moving average of its n past vectors, normalised by that residual's spread on the
fit missions (`target: residual`); the paper does not say what it regresses, and the residual keeps
the loss on the scale of what is actually unknown (see README, "Choices the paper leaves open").
"""

from __future__ import annotations

import hashlib
import json
import shutil
import warnings
import zipfile
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import lightning as L
import numpy as np
import torch
from torch.utils.data import DataLoader, Sampler, TensorDataset

from stbeamsnet.errors import ConfigError
from stbeamsnet.io import digest
from stbeamsnet.model.network import ModelConfig, STBeamsNet

# Lightning's advice that does not apply here: the fingerprint lives beside the checkpoints, and
# a few hundred samples make few batches.
warnings.filterwarnings("ignore", message=r".*exists and is not empty.*")
warnings.filterwarnings("ignore", message=r".*smaller than the logging interval.*")
warnings.filterwarnings("ignore", message=r".*LeafSpec.*")


# Fused: one kernel updates every parameter, the same Adam rule as the per-tensor loop but not the same
# last bits; benchmarks/speed.py measures the step faster with it. Part of every run's fingerprint.
OPTIMIZER = {"name": "Adam", "fused": True}


@dataclass(frozen=True)
class TrainConfig:
    fold: str = "all"  # a test mission, or all
    lr: float = 1e-3  # Adam
    batch_size: int = 64
    max_epochs: int = 12
    patience: int = 4  # epochs without a better validation loss before stopping
    threads: int = 2  # torch intra-op threads (CPU)
    resume: bool = True  # continue an interrupted fold from its last checkpoint
    target: str = "residual"  # residual: v - MA(past) normalised; velocity: v normalised


def residual_stats(target: np.ndarray, dvl_past: np.ndarray) -> dict[str, list[float]]:
    """Return mean and std (3,) of target - mean(dvl_past) on the given samples."""
    r = target.astype(np.float64) - dvl_past.astype(np.float64).mean(axis=1)
    return {"r_mean": r.mean(axis=0).tolist(), "r_std": np.maximum(r.std(axis=0), 1e-6).tolist()}


class ForecastModule(L.LightningModule):
    """ST-BeamsNet with its normalisation, MSE loss and Adam."""

    def __init__(
        self, model: dict, stats: dict, imu_len: int, dvl_len: int, lr: float = 1e-3, target: str = "residual"
    ):
        super().__init__()
        self.save_hyperparameters()
        if target not in ("residual", "velocity"):
            raise ConfigError(f"train.target must be 'residual' or 'velocity', got {target!r}")
        self.net = STBeamsNet(ModelConfig(**model), imu_len=imu_len, imu_channels=6, dvl_len=dvl_len, dvl_channels=3)
        for name in ("imu_mean", "imu_std", "v_mean", "v_std", "r_mean", "r_std"):
            self.register_buffer(name, torch.tensor(stats[name], dtype=torch.float32))

    def _inputs(self, imu, dvl):
        return (imu - self.imu_mean) / self.imu_std, (dvl - self.v_mean) / self.v_std

    def _scaled_target(self, target, dvl):
        if self.hparams.target == "residual":
            return (target - dvl.mean(dim=1) - self.r_mean) / self.r_std
        return (target - self.v_mean) / self.v_std

    def forward(self, imu, dvl):
        """Return the forecast velocity (B, 3) in m/s from raw IMU (B, L, 6) and DVL (B, n, 3)."""
        out = self.net(*self._inputs(imu, dvl))
        if self.hparams.target == "residual":
            return dvl.mean(dim=1) + self.r_mean + out * self.r_std
        return self.v_mean + out * self.v_std

    def _loss(self, batch):
        imu, dvl, target = batch
        return torch.nn.functional.mse_loss(self.net(*self._inputs(imu, dvl)), self._scaled_target(target, dvl))

    def training_step(self, batch, batch_idx):
        loss = self._loss(batch)
        self.log("train_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch[0]))
        return loss

    def validation_step(self, batch, batch_idx):
        loss = self._loss(batch)
        self.log("val_loss", loss, on_step=False, on_epoch=True, prog_bar=True, batch_size=len(batch[0]))

    def configure_optimizers(self):
        return torch.optim.Adam(self.parameters(), lr=self.hparams.lr, fused=OPTIMIZER["fused"])


def _tensors(samples: dict[str, np.ndarray]) -> TensorDataset:
    return TensorDataset(
        *(torch.from_numpy(np.ascontiguousarray(samples[k], dtype=np.float32)) for k in ("imu", "dvl_past", "target"))
    )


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


class WindowsDataModule(L.LightningDataModule):
    """Shuffled batches of the fit samples, ordered batches of the validation samples."""

    def __init__(self, train: dict[str, np.ndarray], val: dict[str, np.ndarray], batch_size: int, seed: int):
        super().__init__()
        self.train, self.val, self.batch_size, self.seed = train, val, batch_size, seed

    def train_dataloader(self):
        data = _tensors(self.train)
        return DataLoader(data, batch_size=self.batch_size, sampler=EpochShuffle(len(data), self.seed))

    def val_dataloader(self):
        return DataLoader(_tensors(self.val), batch_size=1024)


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
) -> ForecastModule:
    """Return the module trained on `train`, early-stopped on `val`, with its best weights loaded.

    With `ckpt_dir`, `last.ckpt` there is rewritten every epoch and `best.ckpt` holds the best
    validation loss; with `cfg.resume` an existing `last.ckpt` is continued rather than restarted.
    """
    torch.set_num_threads(cfg.threads)
    L.seed_everything(seed, workers=True, verbose=False)
    stats = {**stats, **residual_stats(train["target"], train["dvl_past"])}
    module = ForecastModule(
        asdict(model),
        stats,
        imu_len=train["imu"].shape[1],
        dvl_len=train["dvl_past"].shape[1],
        lr=cfg.lr,
        target=cfg.target,
    )
    stop = L.pytorch.callbacks.EarlyStopping(monitor="val_loss", patience=cfg.patience, mode="min")
    all_callbacks = [stop, *callbacks]
    resume_from = None
    if ckpt_dir is not None:
        ckpt_dir = Path(ckpt_dir)
        key = fingerprint(train, val, model, cfg, seed)
        _forget_other_runs(ckpt_dir, key)
        best = L.pytorch.callbacks.ModelCheckpoint(
            dirpath=ckpt_dir,
            filename="best",
            monitor="val_loss",
            mode="min",
            save_last=True,
            enable_version_counter=False,
        )
        all_callbacks.append(best)
        if cfg.resume and (ckpt_dir / "last.ckpt").exists() and _intact(ckpt_dir, key):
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
    trainer.fit(module, WindowsDataModule(train, val, cfg.batch_size, seed), ckpt_path=resume_from)
    if ckpt_dir is not None and (ckpt_dir / "best.ckpt").exists():
        module = load_module(ckpt_dir / "best.ckpt")
    return module.cpu().eval()


def fingerprint(train: dict, val: dict, model: ModelConfig, cfg: TrainConfig, seed: int) -> str:
    """Return a hash of everything that determines a training run (not threads, resume or fold)."""
    run = [
        asdict(model),
        asdict(replace(cfg, threads=0, resume=False, fold="")),
        seed,
        OPTIMIZER,
        digest(train),
        digest(val),
    ]
    return hashlib.sha256(json.dumps(run, sort_keys=True).encode()).hexdigest()


def _forget_other_runs(ckpt_dir: Path, key: str) -> None:
    """Empty `ckpt_dir` unless its checkpoints belong to the run identified by `key`."""
    stamp = ckpt_dir / "fingerprint.txt"
    if stamp.exists() and stamp.read_text().strip() == key:
        return
    shutil.rmtree(ckpt_dir, ignore_errors=True)
    ckpt_dir.mkdir(parents=True)
    stamp.write_text(key + "\n")


def _intact(ckpt_dir: Path, key: str) -> bool:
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
