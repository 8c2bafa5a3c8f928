"""Building blocks shared by the planner and the renderer: RMSNorm, rotary self-attention with an
optional key/value cache, a feed-forward MLP and the flow-time embedding."""

from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.rope import PyramidRope


class RMSNorm(nn.Module):
    """``x / rms(x) * weight`` over the last dimension (the RMSNorm of eq. 14-15)."""

    def __init__(self, dim: int, eps: float = 1e-6, affine: bool = True) -> None:
        super().__init__()
        self.eps = eps
        self.weight = nn.Parameter(torch.ones(dim)) if affine else None

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        xf = x.float()
        y = xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + self.eps)
        if self.weight is not None:
            y = y * self.weight.float()
        return y.to(x.dtype)


def attention(
    q: torch.Tensor, k: torch.Tensor, v: torch.Tensor, mask: torch.Tensor | None = None
) -> torch.Tensor:
    """softmax(q k^T / sqrt(d) [masked]) v for ``(B, heads, N, d)`` tensors; ``mask`` is bool,
    True = attend. On CPU this is two matmuls and a float32 softmax: for the short sequences of
    a world model (a few to a few hundred tokens) that is several times faster than the fused
    kernel there, in bf16 especially; elsewhere the fused kernel is used."""
    if q.device.type != "cpu":
        return F.scaled_dot_product_attention(q, k, v, attn_mask=mask)
    scores = torch.matmul(q, k.transpose(-1, -2)).float() * (q.shape[-1] ** -0.5)
    if mask is not None:
        scores = scores.masked_fill(~mask, float("-inf"))
    return torch.matmul(scores.softmax(-1).to(v.dtype), v)


class SelfAttention(nn.Module):
    """Multi-head self-attention with rotary queries/keys; returns the rotated keys and values so
    a caller can cache them."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.qkv = nn.Linear(dim, 3 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(
        self,
        x: torch.Tensor,  # (B, N, D)
        rope: PyramidRope,
        cos: torch.Tensor,  # (N, pairs)
        sin: torch.Tensor,
        mask: torch.Tensor | None = None,  # (N, N_total) bool, True = attend
        past: tuple[torch.Tensor, torch.Tensor] | None = None,  # (B, heads, M, dh) each
        segments: list[int] | None = None,  # token counts of independent segments
    ) -> tuple[torch.Tensor, tuple[torch.Tensor, torch.Tensor]]:
        """With ``segments``, attention stays inside each run of tokens (a block-diagonal mask
        without the wasted work): projections are batched, only the attention core is split."""
        b, n, d = x.shape
        q, k, v = self.qkv(x).view(b, n, 3, self.heads, d // self.heads).permute(2, 0, 3, 1, 4)
        q, k = rope.apply(q, cos, sin), rope.apply(k, cos, sin)
        if past is not None:
            k = torch.cat([past[0].to(k.dtype), k], dim=2)
            v = torch.cat([past[1].to(v.dtype), v], dim=2)
        if segments is not None and len(segments) > 1:
            parts = zip(q.split(segments, 2), k.split(segments, 2), v.split(segments, 2))
            y = torch.cat([attention(a, b_, c) for a, b_, c in parts], 2)
        else:
            y = attention(q, k, v, mask)
        return self.out(y.transpose(1, 2).reshape(b, n, d)), (k, v)


class CrossAttention(nn.Module):
    """Tokens attend to a small set of condition tokens (the ``crossattn`` action baseline)."""

    def __init__(self, dim: int, heads: int) -> None:
        super().__init__()
        self.heads = heads
        self.q = nn.Linear(dim, dim)
        self.kv = nn.Linear(dim, 2 * dim)
        self.out = nn.Linear(dim, dim)

    def forward(self, x: torch.Tensor, ctx: torch.Tensor) -> torch.Tensor:
        b, n, d = x.shape
        h, dh = self.heads, d // self.heads
        q = self.q(x).view(b, n, h, dh).transpose(1, 2)
        k, v = self.kv(ctx).view(b, ctx.shape[1], 2, h, dh).permute(2, 0, 3, 1, 4)
        y = attention(q, k, v)
        return self.out(y.transpose(1, 2).reshape(b, n, d))


class MLP(nn.Module):
    def __init__(self, dim: int, hidden: int, out: int | None = None) -> None:
        super().__init__()
        self.fc1 = nn.Linear(dim, hidden)
        self.fc2 = nn.Linear(hidden, out or dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc2(F.gelu(self.fc1(x), approximate="tanh"))


class FlowTimeEmbedding(nn.Module):
    """Sinusoidal features of the flow time tau in [0, 1] followed by an MLP."""

    def __init__(self, dim: int, freqs: int = 32) -> None:
        super().__init__()
        half = torch.exp(-math.log(1000.0) * torch.arange(freqs, dtype=torch.float32) / freqs)
        self.register_buffer("freqs", half, persistent=False)
        self.mlp = MLP(2 * freqs, dim, dim)

    def forward(self, tau: torch.Tensor) -> torch.Tensor:  # (...,) -> (..., dim)
        arg = tau.float().unsqueeze(-1) * 1000.0 * self.freqs
        return self.mlp(torch.cat([torch.cos(arg), torch.sin(arg)], dim=-1))
