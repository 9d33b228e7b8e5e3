"""ST-BeamsNet: forecasts the AUV body-frame velocity from the IMU window and the past DVL vectors.

Two branches, one per sensor, each: patch embedding -> encoder (b SABs) -> decoder
FFN(SAB(PMA_k(Z))); the two (k, D) outputs are flattened, concatenated and regressed to the
3-vector velocity by Linear -> ReLU -> Linear.

What the paper leaves open, and what this file does:
- Patch size gamma: gamma consecutive samples form one patch (the ViT meaning), and the
  Conv1d with kernel alpha and stride beta runs over patches. That is one Conv1d over the
  samples with kernel alpha*gamma and stride beta*gamma (weights (D, C, alpha*gamma)), which
  is how it is computed. Windows are aligned to the newest sample: a length gamma does not
  divide is zero-padded at the oldest end (inputs are normalised, so zero is the mean), and
  a stride remainder is dropped there too, never the newest samples. Each branch yields
  N = (ceil(L / gamma) - alpha) // beta + 1 tokens.
- The same alpha, beta, gamma serve both branches (one set of keys in Table 1). The DVL
  branch has only n = 3 steps, which bounds alpha <= ceil(3 / gamma).
- Attention is scaled by 1/sqrt(D / h), the head size (see blocks.py).
- The head's hidden width is D: Linear(2 k D, D) -> ReLU -> Linear(D, 3).
- Weight init: PyTorch defaults for Conv1d, Linear and LayerNorm; the PMA seeds are
  Xavier-uniform, as in the set_transformer reference code.
"""

import numbers
from dataclasses import dataclass, fields

import torch
import torch.nn as nn
import torch.nn.functional as F

from stbeamsnet.errors import ConfigError
from stbeamsnet.model.blocks import FFN, PMA, SAB


@dataclass(frozen=True)
class ModelConfig:
    alpha: int = 2  # patch-embedding kernel size, in patches (Table 1)
    beta: int = 1  # patch-embedding stride, in patches
    gamma: int = 10  # patch size: samples per patch of the IMU branch
    D: int = 64  # Conv1d filters = latent width of every block
    h: int = 8  # attention heads; D must be divisible by h
    ffe: int = 128  # feed-forward expansion: hidden width of every FFN
    b: int = 2  # SABs stacked in each encoder
    k: int = 3  # PMA seed vectors: each branch outputs k x D
    dvl_gamma: int = 1  # patch size of the DVL branch (Table 1's gamma = 1 serves both branches)
    integrals: bool = True  # add each IMU channel's integral to the target epoch as a channel (velocity and
    # attitude increments since every sample, so since every past DVL vector)
    rotation: bool = True  # add the products of each gyro axis with each axis of the mean past DVL vector as
    # channels: the terms of the body frame's transport acceleration -omega x v (rotation_terms)
    levelled: bool = True  # take the levelled acceleration (the dataset's IMU channels 6..8, data/levelling.py)
    # as channels; false: the 6 raw channels alone, as in the paper


# The paper's Table 1, which the paper setup (paper_setup.model), the tests and the benchmarks name.
TABLE1 = ModelConfig(
    alpha=2,
    beta=1,
    gamma=1,
    D=128,
    h=8,
    ffe=256,
    b=2,
    k=3,
    dvl_gamma=1,
    integrals=False,
    rotation=False,
    levelled=False,
)


def n_patches(length: int, gamma: int) -> int:
    """Returns the number of patches of gamma samples that cover `length` samples: ceil(length / gamma)."""
    return -(-length // gamma)


def n_tokens(length: int, alpha: int, beta: int, gamma: int) -> int:
    """Returns the number of tokens the patch embedding makes of a sequence of `length` samples."""
    return (n_patches(length, gamma) - alpha) // beta + 1


def check_config(cfg: ModelConfig, imu_len: int, dvl_len: int) -> None:
    """Returns nothing; raises ConfigError naming the model.<key> if cfg cannot take these lengths."""
    for f in fields(cfg):
        v = getattr(cfg, f.name)
        if f.name in ("integrals", "rotation", "levelled"):
            if not isinstance(v, bool):
                raise ConfigError(f"model.{f.name} must be true or false, got {v!r}")
            continue
        if not isinstance(v, numbers.Integral) or isinstance(v, bool):
            raise ConfigError(f"model.{f.name} must be an integer, got {v!r}")
        if v < 1:
            raise ConfigError(f"model.{f.name} must be >= 1, got {v}")
    for name, n in (("imu_len", imu_len), ("dvl_len", dvl_len)):
        if not isinstance(n, numbers.Integral) or n < 1:
            raise ConfigError(f"{name} must be a positive integer, got {n!r}")
    if cfg.D % cfg.h:
        raise ConfigError(f"model.D={cfg.D} must be divisible by model.h={cfg.h} (head size D/h)")
    if cfg.beta > cfg.alpha:
        raise ConfigError(
            f"model.beta={cfg.beta} must be <= model.alpha={cfg.alpha}: a stride longer than "
            "the kernel would skip samples"
        )
    for branch, length, key, gamma in (
        ("IMU", imu_len, "gamma", cfg.gamma),
        ("DVL", dvl_len, "dvl_gamma", cfg.dvl_gamma),
    ):
        if gamma > length:
            raise ConfigError(f"model.{key}={gamma} is longer than the {branch} branch's {length} samples")
        patches = n_patches(length, gamma)
        if cfg.alpha > patches:
            raise ConfigError(
                f"model.alpha={cfg.alpha} is longer than the {branch} branch's {patches} patches "
                f"({length} samples, model.{key}={gamma}); need model.alpha <= {patches}"
            )


class PatchEmbedding(nn.Module):
    """Conv1d over patches of gamma samples, aligned to the newest sample: (B, L, C) -> (B, N, D)."""

    def __init__(self, C: int, D: int, alpha: int, beta: int, gamma: int):
        super().__init__()
        self.alpha, self.beta, self.gamma = alpha, beta, gamma
        self.conv = nn.Conv1d(C, D, kernel_size=alpha * gamma, stride=beta * gamma)

    def forward(self, x):
        L = x.shape[1]
        patches = n_patches(L, self.gamma)
        # Zero-pad to whole patches and drop the stride remainder, both at the oldest end,
        # so that the last window always ends at the newest sample.
        start = (patches - self.alpha) % self.beta * self.gamma - (patches * self.gamma - L)
        x = F.pad(x, (0, 0, -start, 0)) if start < 0 else x[:, start:]
        # The convolution as one matmul over unfolded windows: the same weights and numbers,
        # but no (B, C, L) transposes or contiguous copies and no oneDNN call set-up (measured
        # ~0.1 ms off a forecast and ~3 % off a training step).
        if torch.onnx.is_in_onnx_export():  # the TorchScript-based exporter has no unfold of a free batch size
            return self.conv(x.transpose(1, 2)).transpose(1, 2)  # (B, N, D)
        K, S = self.conv.kernel_size[0], self.conv.stride[0]
        w = x.unfold(1, K, S).flatten(2)  # (B, N, C*K), ordered as the (D, C, K) weights
        return F.linear(w, self.conv.weight.flatten(1), self.conv.bias)  # (B, N, D)


class Branch(nn.Module):
    """One sensor's path: patch embedding -> b SABs -> FFN(SAB(PMA_k(Z))), (B, L, C) -> (B, k, D)."""

    def __init__(self, cfg: ModelConfig, channels: int, gamma: int):
        super().__init__()
        D, h, ffe = cfg.D, cfg.h, cfg.ffe
        self.embed = PatchEmbedding(channels, D, cfg.alpha, cfg.beta, gamma)
        self.encoder = nn.ModuleList(SAB(D, h, ffe) for _ in range(cfg.b))
        self.pma = PMA(D, h, ffe, cfg.k)
        self.sab = SAB(D, h, ffe)
        self.ffn = FFN(D, ffe)

    def forward(self, x):
        z = self.embed(x)  # (B, N, D)
        for sab in self.encoder:
            z = sab(z)  # (B, N, D)
        return self.ffn(self.sab(self.pma(z)))  # (B, k, D)


class STBeamsNet(nn.Module):
    """The two branches and the regression head; input lengths come from the data."""

    def __init__(
        self,
        cfg: ModelConfig,
        imu_len: int = 100,
        imu_channels: int = 6,
        dvl_len: int = 3,
        dvl_channels: int = 3,
    ):
        super().__init__()
        check_config(cfg, imu_len, dvl_len)
        self.cfg = cfg
        self.imu_branch = Branch(cfg, imu_channels, cfg.gamma)
        self.dvl_branch = Branch(cfg, dvl_channels, cfg.dvl_gamma)
        self.head = nn.Sequential(nn.Linear(2 * cfg.k * cfg.D, cfg.D), nn.ReLU(), nn.Linear(cfg.D, 3))

    def forward(self, imu, dvl):
        """Returns the forecast velocity (B, 3) from imu (B, imu_len, C) and dvl (B, n, 3), normalised."""
        a = self.imu_branch(imu).flatten(1)  # (B, k*D)
        c = self.dvl_branch(dvl).flatten(1)  # (B, k*D)
        return self.head(torch.cat([a, c], dim=1))  # (B, 3)


def count_parameters(model: nn.Module) -> int:
    """Returns the number of trainable parameters."""
    return sum(p.numel() for p in model.parameters() if p.requires_grad)


def integrals(imu: torch.Tensor) -> torch.Tensor:
    """Returns each channel's sum over the samples after each sample (B, L, C): the increment of velocity (acc) and
    attitude (gyro) from that sample to the target epoch, in samples; the normalisation takes the time step."""
    total = torch.flip(torch.cumsum(torch.flip(imu, [1]), dim=1), [1])  # sum over s >= t
    return total - imu  # (B, L, C)


def rotation_terms(imu: torch.Tensor, dvl: torch.Tensor) -> torch.Tensor:
    """Returns the 9 products gyro_i * v_j (B, L, 9) of every IMU sample with the mean past DVL vector v.

    In the body frame dv/dt = a - omega x v: on the real logs the along-track velocity change follows
    yaw rate x lateral velocity (correlation up to 0.68 per trajectory), which the two branches see only
    apart. All nine products rather than the cross product, so that IMU and DVL axis conventions that
    differ (a flipped axis) still give each term its own learnable sign.
    """
    v = dvl.mean(dim=1)  # (B, 3)
    return (imu[:, :, 3:6, None] * v[:, None, None, :]).flatten(2)  # (B, L, 9), gyro-major


def raw_channels(cfg: ModelConfig) -> int:
    """Returns how many of the dataset's IMU channels the model takes: acc and gyro, and the levelled acceleration."""
    return 9 if cfg.levelled else 6


def input_channels(imu: torch.Tensor, dvl: torch.Tensor, cfg: ModelConfig) -> torch.Tensor:
    """Returns the IMU branch's input (B, L, C) before normalisation: the raw channels it takes (raw_channels;
    more in `imu` are dropped), then the rotation terms (model.rotation), then the integrals of all of them
    (model.integrals)."""
    if imu.shape[2] < raw_channels(cfg):
        raise ValueError(
            f"the IMU windows hold {imu.shape[2]} channels and model.levelled needs {raw_channels(cfg)}: "
            "acc, gyro and the levelled acceleration of the dataset stage (rerun it: dvc repro dataset)"
        )
    imu = imu[:, :, : raw_channels(cfg)]
    if cfg.rotation:
        imu = torch.cat([imu, rotation_terms(imu, dvl)], dim=2)
    if cfg.integrals:
        imu = torch.cat([imu, integrals(imu)], dim=2)
    return imu


def n_input_channels(cfg: ModelConfig) -> int:
    """Returns the channel count C of input_channels."""
    return (raw_channels(cfg) + 9 * cfg.rotation) * (2 if cfg.integrals else 1)
