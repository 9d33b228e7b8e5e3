"""Set-Transformer blocks (FFN, multi-head attention, MAB, SAB, PMA) on batched sets (B, N, D).

As in the paper, the blocks have no positional encoding and no dropout: a block sees a set.
"""

import torch
import torch.nn as nn
import torch.nn.functional as F


class FFN(nn.Module):
    """Row-wise feed-forward network: Linear(D, FFE), ReLU, Linear(FFE, D)."""

    def __init__(self, D: int, ffe: int):
        super().__init__()
        self.fc1 = nn.Linear(D, ffe)
        self.fc2 = nn.Linear(ffe, D)

    def forward(self, x):
        return self.fc2(F.relu(self.fc1(x)))


class MultiHeadAttention(nn.Module):
    """Multihead(X, Y, Y): h heads of size D / h, concatenated and projected by W^O."""

    def __init__(self, D: int, h: int):
        super().__init__()
        if D % h:
            raise ValueError(f"D={D} must be divisible by h={h}")
        self.h = h
        # Separate Q, K, V projections: a fused (3D, D) one measured no faster here, and its
        # backward has to stack and re-lay the three gradients, two extra copies per block.
        self.q = nn.Linear(D, D)
        self.k = nn.Linear(D, D)
        self.v = nn.Linear(D, D)
        self.o = nn.Linear(D, D)

    def forward(self, x, y):
        if torch.onnx.is_in_onnx_export():
            return self.onnx_forward(x, y)
        B, Nx, D = x.shape

        def heads(t):  # (B, N, D) -> (B, h, N, D/h), a view
            return t.view(B, t.shape[1], self.h, D // self.h).transpose(1, 2)

        # Scaled by 1/sqrt(D/h), the head size, as in the paper's per-head attention and
        # SDPA's default. The reference set_transformer code divides by sqrt(D), a known
        # issue there that flattens every softmax by a further factor sqrt(h).
        o = F.scaled_dot_product_attention(heads(self.q(x)), heads(self.k(y)), heads(self.v(y)))
        # SDPA lays its output out as (B, Nx, h, D/h), so merging the heads copies nothing.
        return self.o(o.transpose(1, 2).reshape(B, Nx, D))  # (B, Nx, D)

    def onnx_forward(self, x, y):
        """forward as the ONNX file computes it: the same numbers, with shapes fixed at export but the batch's.

        The TorchScript-based exporter turns each view of a shape read at run time into a Shape, Gather,
        Unsqueeze and Concat chain, and SDPA's default scale into a Shape, Cast and Sqrt chain: 464 of the
        configured model's 1048 nodes, 12 to 18 % of its forecast time at batch 1 (docs/outages.md).
        """
        D = self.o.in_features
        d = D // self.h
        q, k, v = (SplitHeads.apply(t, self.h, d).transpose(1, 2) for t in (self.q(x), self.k(y), self.v(y)))
        o = F.scaled_dot_product_attention(q, k, v, scale=d**-0.5)  # SDPA's default, as a constant
        return self.o(MergeHeads.apply(o.transpose(1, 2), D))  # (B, Nx, D)


class SplitHeads(torch.autograd.Function):
    """(B, N, D) -> (B, N, h, d), exported as one Reshape to the constant shape [0, -1, h, d] (0: the batch's)."""

    @staticmethod
    def forward(ctx, t, h: int, d: int):
        return t.unflatten(-1, (h, d))

    @staticmethod
    def symbolic(g, t, h: int, d: int):
        return g.op("Reshape", t, g.op("Constant", value_t=torch.tensor([0, -1, h, d])))


class MergeHeads(torch.autograd.Function):
    """(B, N, h, d) -> (B, N, D), exported as one Reshape to the constant shape [0, -1, D]."""

    @staticmethod
    def forward(ctx, t, D: int):
        return t.flatten(2)

    @staticmethod
    def symbolic(g, t, D: int):
        return g.op("Reshape", t, g.op("Constant", value_t=torch.tensor([0, -1, D])))


class MAB(nn.Module):
    """MAB(X, Y): L = LayerNorm(X + Multihead(X, Y, Y)); LayerNorm(L + FFN(L))."""

    def __init__(self, D: int, h: int, ffe: int):
        super().__init__()
        self.attn = MultiHeadAttention(D, h)
        self.ln1 = nn.LayerNorm(D)
        self.ffn = FFN(D, ffe)
        self.ln2 = nn.LayerNorm(D)

    def forward(self, x, y):
        l = self.ln1(x + self.attn(x, y))  # (B, Nx, D)
        return self.ln2(l + self.ffn(l))  # (B, Nx, D)


class SAB(MAB):
    """SAB(X) = MAB(X, X): self-attention among the elements of the set."""

    def forward(self, x):
        return super().forward(x, x)


class PMA(nn.Module):
    """PMA_k(Z) = MAB(S, FFN(Z)): pools a set of any size into k learned seed vectors S."""

    def __init__(self, D: int, h: int, ffe: int, k: int):
        super().__init__()
        self.S = nn.Parameter(torch.empty(k, D))
        nn.init.xavier_uniform_(self.S)
        self.ffn = FFN(D, ffe)
        self.mab = MAB(D, h, ffe)

    def forward(self, z):
        s = self.S.expand(z.shape[0], -1, -1)  # (B, k, D)
        return self.mab(s, self.ffn(z))  # (B, k, D)
