import dataclasses
import re

import pytest
import torch
import torch.nn.functional as F

from stbeamsnet.errors import ConfigError
from stbeamsnet.model.network import (
    TABLE1,
    ModelConfig,
    PatchEmbedding,
    STBeamsNet,
    check_config,
    count_parameters,
    n_tokens,
)

TINY = ModelConfig(gamma=1, D=16, h=2, ffe=32, b=1, k=1, integrals=False, rotation=False, levelled=False)


@pytest.mark.parametrize(
    "cfg,imu_len,dvl_len",
    [
        (TABLE1, 100, 3),
        (TINY, 100, 3),
        (ModelConfig(D=24, h=3, ffe=8, b=1, k=4), 50, 3),
        (ModelConfig(alpha=3, beta=2, D=32, h=4, ffe=16, b=3, k=2), 100, 3),
        (ModelConfig(gamma=2, dvl_gamma=2, D=16, h=4, ffe=16, k=2), 100, 3),  # DVL: 2 patches, 1 token
        (ModelConfig(gamma=10, D=16, h=4, ffe=16, k=2), 300, 3),  # coarse IMU patches, every DVL vector a token
        (ModelConfig(alpha=1, gamma=3, D=16, h=1, ffe=16, b=1, k=2), 100, 3),  # 100 % 3 != 0
        (ModelConfig(alpha=1, gamma=1, D=8, h=2, ffe=8, b=1, k=1), 7, 1),  # one DVL vector
    ],
)
def test_forward_shape(cfg, imu_len, dvl_len):
    torch.manual_seed(0)
    model = STBeamsNet(cfg, imu_len=imu_len, dvl_len=dvl_len)
    out = model(torch.randn(5, imu_len, 6), torch.randn(5, dvl_len, 3))
    assert out.shape == (5, 3)
    assert torch.isfinite(out).all()


@pytest.mark.parametrize(
    "L,alpha,beta,gamma,N",
    [(100, 2, 1, 1, 99), (100, 3, 2, 1, 49), (100, 2, 1, 3, 33), (3, 2, 1, 2, 1), (7, 1, 1, 7, 1)],
)
def test_patch_embedding_token_count(L, alpha, beta, gamma, N):
    assert n_tokens(L, alpha, beta, gamma) == N
    pe = PatchEmbedding(2, 4, alpha, beta, gamma)
    assert pe(torch.randn(3, L, 2)).shape == (3, N, 4)


def test_patch_embedding_is_the_conv1d_of_the_paper():
    torch.manual_seed(0)
    pe = PatchEmbedding(6, 8, alpha=2, beta=1, gamma=1)
    x = torch.randn(4, 100, 6)
    torch.testing.assert_close(pe(x), pe.conv(x.transpose(1, 2)).transpose(1, 2))


def test_patch_embedding_pads_and_aligns_at_the_oldest_end():
    torch.manual_seed(0)
    # gamma = 3 on 10 samples: 2 zeros before the oldest sample, 4 patches of 3 samples
    pe = PatchEmbedding(2, 5, alpha=2, beta=1, gamma=3)
    x = torch.randn(1, 10, 2)
    padded = torch.cat([torch.zeros(1, 2, 2), x], dim=1)
    torch.testing.assert_close(pe(x), pe.conv(padded.transpose(1, 2)).transpose(1, 2))
    # alpha = 2, beta = 2 on 5 samples: the oldest sample is the one dropped, never the newest
    pe = PatchEmbedding(1, 3, alpha=2, beta=2, gamma=1)
    x = torch.randn(1, 5, 1)
    y = x.clone()
    y[0, 0] += 1.0
    assert torch.equal(pe(x), pe(y))
    y = x.clone()
    y[0, -1] += 1.0
    assert not torch.equal(pe(x)[0, -1], pe(y)[0, -1])


def test_table1_parameter_count():
    # Hand count. Linear(i, o) has i*o + o; MAB = 4 Linear(D, D) + 2 LayerNorm + FFN.
    D, ffe, k, b = 128, 256, 3, 2
    ffn = D * ffe + ffe + ffe * D + D
    mab = 4 * (D * D + D) + 2 * 2 * D + ffn
    branch_tail = b * mab + (k * D + ffn + mab) + mab + ffn  # encoder, PMA, SAB, FFN
    imu = 6 * 2 * D + D + branch_tail
    dvl = 3 * 2 * D + D + branch_tail
    head = 2 * k * D * D + D + D * 3 + 3
    model = STBeamsNet(TABLE1)
    assert count_parameters(model) == imu + dvl + head == 1_425_667


def _step(seed: int):
    torch.manual_seed(seed)
    # Two PMA seeds: with one, the SAB's softmax over it is 1 whatever its queries and keys, which then get no
    # gradient at all (only the kernels' rounding, on some CPUs).
    model = STBeamsNet(dataclasses.replace(TINY, k=2))
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    g = torch.Generator().manual_seed(seed)
    imu, dvl, y = torch.randn(8, 100, 6, generator=g), torch.randn(8, 3, 3, generator=g), torch.randn(8, 3, generator=g)
    loss = F.mse_loss(model(imu, dvl), y)
    loss.backward()
    grads = {n: p.grad.clone() for n, p in model.named_parameters()}
    opt.step()
    return model(imu, dvl).detach(), grads


def test_same_seed_same_numbers_and_every_parameter_learns():
    out1, grads = _step(0)
    out2, _ = _step(0)
    assert torch.equal(out1, out2)
    assert not torch.equal(out1, _step(1)[0])
    unused = [n for n, g in grads.items() if not g.abs().sum() > 0]
    assert unused == []


def test_runs_under_deterministic_algorithms():
    torch.use_deterministic_algorithms(True)
    try:
        out1, _ = _step(0)
    finally:
        torch.use_deterministic_algorithms(False)
    assert torch.equal(out1, _step(0)[0])


def test_samples_in_a_batch_do_not_interact():
    torch.manual_seed(0)
    model = STBeamsNet(TINY)
    imu, dvl = torch.randn(4, 100, 6), torch.randn(4, 3, 3)
    full = model(imu, dvl)
    imu2, dvl2 = imu.clone(), dvl.clone()
    imu2[1:] += 5.0
    dvl2[1:] -= 5.0
    torch.testing.assert_close(model(imu2, dvl2)[0], full[0], rtol=1e-5, atol=1e-6)


def test_output_depends_on_both_branches():
    torch.manual_seed(0)
    model = STBeamsNet(TINY)
    imu, dvl = torch.randn(2, 100, 6), torch.randn(2, 3, 3)
    out = model(imu, dvl)
    assert not torch.allclose(out, model(imu + 1.0, dvl))
    assert not torch.allclose(out, model(imu, dvl + 1.0))


@pytest.mark.parametrize(
    "change,imu_len,dvl_len,message",
    [
        (dict(D=100), 100, 3, "model.D=100 must be divisible by model.h=8"),
        (dict(h=0), 100, 3, "model.h must be >= 1"),
        (dict(alpha=0), 100, 3, "model.alpha must be >= 1"),
        (dict(beta=-1), 100, 3, "model.beta must be >= 1"),
        (dict(gamma=0), 100, 3, "model.gamma must be >= 1"),
        (dict(ffe=0), 100, 3, "model.ffe must be >= 1"),
        (dict(b=0), 100, 3, "model.b must be >= 1"),
        (dict(k=0), 100, 3, "model.k must be >= 1"),
        (dict(D=128.0), 100, 3, "model.D must be an integer"),
        (dict(k=True), 100, 3, "model.k must be an integer"),
        (dict(alpha=4), 100, 3, "model.alpha=4 is longer than the DVL branch's 3 patches"),
        (dict(alpha=3, beta=1, dvl_gamma=2), 100, 3, "model.alpha=3 is longer than the DVL branch's 2 patches"),
        (dict(alpha=2), 1, 3, "model.alpha=2 is longer than the IMU branch's 1 patches"),
        (dict(alpha=2, beta=3), 100, 3, "model.beta=3 must be <= model.alpha=2"),
        (dict(dvl_gamma=4, alpha=1), 100, 3, "model.dvl_gamma=4 is longer than the DVL branch's 3 samples"),
        (dict(gamma=200, alpha=1), 100, 3, "model.gamma=200 is longer than the IMU branch's 100 samples"),
        (dict(), 0, 3, "imu_len must be a positive integer"),
        (dict(), 100, 0, "dvl_len must be a positive integer"),
    ],
)
def test_invalid_config_names_the_key(change, imu_len, dvl_len, message):
    cfg = dataclasses.replace(TABLE1, **change)
    with pytest.raises(ConfigError, match=re.escape(message)):
        check_config(cfg, imu_len, dvl_len)
    with pytest.raises(ConfigError, match=r"model\.|_len"):
        STBeamsNet(cfg, imu_len=imu_len, dvl_len=dvl_len)
