import pytest
import torch
import torch.nn as nn

from stbeamsnet.model.blocks import FFN, MAB, PMA, SAB, MultiHeadAttention


def reference_attention(attn: MultiHeadAttention, x, y):
    """torch's own nn.MultiheadAttention with attn's weights: scaled by 1/sqrt(head size)."""
    D = x.shape[-1]
    ref = nn.MultiheadAttention(D, attn.h, batch_first=True)
    with torch.no_grad():
        ref.in_proj_weight.copy_(torch.cat([attn.q.weight, attn.k.weight, attn.v.weight]))
        ref.in_proj_bias.copy_(torch.cat([attn.q.bias, attn.k.bias, attn.v.bias]))
        ref.out_proj.weight.copy_(attn.o.weight)
        ref.out_proj.bias.copy_(attn.o.bias)
    return ref(x, y, y, need_weights=False)[0]


def test_ffn_matches_hand_computation():
    ffn = FFN(2, 3)
    with torch.no_grad():
        ffn.fc1.weight.copy_(torch.tensor([[1.0, 0.0], [0.0, 1.0], [1.0, -1.0]]))
        ffn.fc1.bias.copy_(torch.tensor([0.0, -1.0, 0.0]))
        ffn.fc2.weight.copy_(torch.tensor([[1.0, 1.0, 1.0], [2.0, 0.0, -1.0]]))
        ffn.fc2.bias.copy_(torch.tensor([0.5, 0.0]))
    x = torch.tensor([[[2.0, 3.0]]])
    # hidden = relu([2, 2, -1]) = [2, 2, 0]; out = [4 + 0.5, 4 - 0]
    assert torch.equal(ffn(x), torch.tensor([[[4.5, 4.0]]]))


@pytest.mark.parametrize("D,h", [(16, 1), (16, 4), (24, 3), (128, 8)])
def test_attention_matches_torch_reference_and_head_size_scaling(D, h):
    torch.manual_seed(0)
    attn = MultiHeadAttention(D, h)
    x, y = torch.randn(2, 5, D), torch.randn(2, 7, D)
    out = attn(x, y)
    assert out.shape == (2, 5, D)
    torch.testing.assert_close(out, reference_attention(attn, x, y), rtol=1e-5, atol=1e-5)


def test_attention_single_head_by_hand():
    attn = MultiHeadAttention(2, 1)
    with torch.no_grad():
        for lin in (attn.q, attn.k, attn.v, attn.o):
            lin.weight.copy_(torch.eye(2))
            lin.bias.zero_()
    x = torch.tensor([[[1.0, 0.0]]])
    y = torch.tensor([[[2.0, 0.0], [0.0, 0.0]]])
    # scores = [2, 0] / sqrt(2); weights = softmax; output = weights @ y
    w0 = 1 / (1 + torch.exp(torch.tensor(-2 / 2**0.5)))
    torch.testing.assert_close(attn(x, y), torch.tensor([[[2 * w0.item(), 0.0]]]))


def test_mab_follows_the_paper_formula():
    torch.manual_seed(1)
    mab = MAB(16, 4, 32)
    x, y = torch.randn(3, 4, 16), torch.randn(3, 6, 16)
    l = mab.ln1(x + reference_attention(mab.attn, x, y))
    expected = mab.ln2(l + mab.ffn(l))
    torch.testing.assert_close(mab(x, y), expected, rtol=1e-5, atol=1e-5)


def test_sab_is_permutation_equivariant():
    torch.manual_seed(2)
    sab = SAB(16, 4, 32)
    x = torch.randn(2, 9, 16)
    perm = torch.randperm(9)
    torch.testing.assert_close(sab(x[:, perm]), sab(x)[:, perm], rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("k", [1, 3])
def test_pma_is_permutation_invariant_and_pools_any_size(k):
    torch.manual_seed(3)
    pma = PMA(16, 2, 32, k)
    z = torch.randn(2, 11, 16)
    out = pma(z)
    assert out.shape == (2, k, 16)
    perm = torch.randperm(11)
    torch.testing.assert_close(pma(z[:, perm]), out, rtol=1e-5, atol=1e-5)
    assert pma(torch.randn(2, 2, 16)).shape == (2, k, 16)
    # not a constant: the pooled vectors depend on the set
    assert not torch.allclose(pma(z), pma(z + 1.0))


def test_attention_rejects_heads_not_dividing_width():
    with pytest.raises(ValueError, match="D=10 must be divisible by h=4"):
        MultiHeadAttention(10, 4)
