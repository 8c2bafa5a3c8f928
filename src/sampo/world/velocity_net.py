"""The renderer's velocity network ``v_theta^s`` (eq. 11, with the ACVF of eq. 13-15) on held
weights, for the inference path of :mod:`sampo.world.sampler`.

Its ``forward`` computes what :meth:`FlowRenderer.velocity` computes for one scale, in the same
order and dtypes, from the per-scale plan (:meth:`FlowRenderer.prepare`) and one row of the
sampler's flow-time table, with every matmul on a :class:`~sampo.world.packed.PackedLinear`.
It is also the module that ``torch.compile`` compiles on the compiled path.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.layers import attention
from sampo.world.packed import PackedLinear


def table_parts(row: torch.Tensor, depth: int) -> list[tuple[torch.Tensor, ...]]:
    """One row of the sampler's flow-time table ``(B, n, 6 depth d + 2 d)`` as views: per block
    ``(shift1, 1 + scale1, gate1, shift2, 1 + scale2, gate2)``, then the head's
    ``(shift, 1 + scale)`` (:meth:`FastSampler.time_table`)."""
    d = row.shape[-1] // (6 * depth + 2)
    parts = row.split(d, dim=-1)
    return [parts[6 * i : 6 * i + 6] for i in range(depth)] + [parts[6 * depth :]]


class HeldAcvf(nn.Module):
    def __init__(self, acvf, dtype: torch.dtype) -> None:
        super().__init__()
        self.eps = acvf.norm.eps
        self.register_buffer("rms_weight", acvf.norm.weight.detach().float().clone())
        self.w_o, self.mask_u = PackedLinear(acvf.w_o, dtype), PackedLinear(acvf.mask_u, dtype)
        self.mask_out = PackedLinear(acvf.mask_out, dtype)

    def forward(self, h: torch.Tensor, prep: dict, cd: torch.dtype) -> torch.Tensor:
        """``eta_s m ⊙ (g ⊙ Phi_s(u, ā))`` of eq. (13)-(15), as ``ACVF.forward``."""
        xf = cast(h, torch.float32)
        u = xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + self.eps)
        u = cast(u * self.rms_weight, h.dtype)
        phi = self.w_o(cast(u * cast(prep["b"], u.dtype), cd))
        m = torch.sigmoid(self.mask_out(F.silu(self.mask_u(cast(u, cd)) + prep["mask_h"])))
        return cast(prep["eta"], phi.dtype) * m * (prep["g_tok"] * phi)


class HeldBlock(nn.Module):
    def __init__(self, blk, dtype: torch.dtype) -> None:
        super().__init__()
        self.ada = PackedLinear(blk.ada, dtype)
        self.qkv, self.out = PackedLinear(blk.attn.qkv, dtype), PackedLinear(blk.attn.out, dtype)
        d = blk.attn.out.in_features
        self.v = PackedLinear(blk.attn.qkv, dtype, rows=slice(2 * d, 3 * d))  # one-token scales
        self.fc1, self.fc2 = PackedLinear(blk.mlp.fc1, dtype), PackedLinear(blk.mlp.fc2, dtype)
        self.eps1, self.eps2 = blk.norm1.eps, blk.norm2.eps
        self.heads = blk.attn.heads
        self.acvf = None if blk.acvf is None else HeldAcvf(blk.acvf, dtype)


class VelocityNet(nn.Module):
    """The renderer's velocity network with held weights; its ``forward`` is what
    ``torch.compile`` compiles."""

    def __init__(self, r, dtype: torch.dtype, fused: bool) -> None:
        super().__init__()
        self.dtype, self.fused, self.rope = dtype, fused, r.rope
        # dtype of the residual stream, its norms, adaLN modulation and gates: float32 as the
        # reference. bf16 (set by benchmarks/fused_stream.py) drops the casts around every matmul
        # but gave no gain beyond the noise (docs/speed.md) for 3.5x the gap, so it is not used
        self.stream = torch.float32
        self.x_proj = PackedLinear(r.x_proj, dtype)
        self.blocks = nn.ModuleList(HeldBlock(b, dtype) for b in r.blocks)
        self.ada_out, self.drift_head = (
            PackedLinear(r.ada_out, dtype),
            PackedLinear(r.drift_head, dtype),
        )
        self.head_acvf = None if r.head_acvf is None else HeldAcvf(r.head_acvf, dtype)
        self.eps_out = r.norm_out.eps

    def forward(self, x_tau, context, rot, table, preps, head_prep, packed=None):
        """``(v, v_drift, Delta v_ctrl)`` of one scale, each ``(B, C, H, W)`` float32, as
        :meth:`FlowRenderer.velocity` (``None`` for the parts a mode lacks).

        ``packed = (sizes, seg)``: several scales in one call (:mod:`sampo.world.scale_packing`).
        ``x_tau`` is then their tokens ``(B, N, C)``, ``sizes`` the token count of each scale
        and ``seg (N,)`` the scale segment of each token; the table row is per segment
        ``(B, n, 6 L d + 2 d)``, attention stays inside each segment, and the outputs are tokens
        ``(B, N, C)`` float32."""
        cd, st = self.dtype, self.stream
        sizes, seg = packed if packed is not None else (None, None)

        def tok(t):  # per-segment modulation -> per token
            return t if seg is None else t.index_select(1, seg)

        mod = table_parts(tok(table), len(self.blocks))
        b = c = hh = ww = None  # bound on every path: as_map closes over them (dynamo reads cells)
        if packed is None:
            b, c, hh, ww = x_tau.shape
            x_tau = x_tau.flatten(2).transpose(1, 2).contiguous()
        h = self.x_proj(cast(x_tau, cd))
        h = h + context if st == torch.float32 else cast(h, st) + cast(context, st)
        for i, blk in enumerate(self.blocks):
            sh1, sc1, g1, sh2, sc2, g2 = mod[i]
            a = F.layer_norm(h, h.shape[-1:], eps=blk.eps1) * sc1 + sh1
            h = h + g1 * self._attention(blk, cast(a, cd), rot, sizes)
            a = cast(F.layer_norm(h, h.shape[-1:], eps=blk.eps2) * sc2 + sh2, cd)
            if self.fused:
                hid = blk.fc1(a, fused_gelu=True)
            else:
                hid = F.gelu(blk.fc1(a), approximate="tanh")
            h = h + g2 * blk.fc2(hid)
            if blk.acvf is not None:
                r = blk.acvf(h, preps[i], cd)
                h = h + (r if st == torch.float32 else cast(r, st))
        shift, scale = mod[-1]
        a = F.layer_norm(h, h.shape[-1:], eps=self.eps_out) * scale + shift
        drift = self.drift_head(cast(a, cd))
        control = None if self.head_acvf is None else self.head_acvf(h, head_prep, cd)
        v = drift if control is None else drift + control

        def as_map(t):
            if packed is not None:
                return t.float()
            return t.transpose(1, 2).reshape(b, c, hh, ww).float()

        if control is None:
            return as_map(v), None, None
        return as_map(v), as_map(drift), as_map(control)

    def _attention(self, blk: HeldBlock, a: torch.Tensor, rot, sizes=None) -> torch.Tensor:
        """``SelfAttention`` without cache: rotary q and k in one call, then
        :func:`sampo.world.layers.attention` (with ``fused``: SDPA where that is faster), inside
        each segment of ``sizes`` where given (as ``SelfAttention``'s ``segments``). A single
        token attends to itself with weight exactly 1: its output is its value (same bits)."""
        b, n, d = a.shape
        if n == 1:
            return blk.out(blk.v(a))
        qkv = blk.qkv(a).view(b, n, 3, blk.heads, d // blk.heads)
        qk = qkv[:, :, :2]  # rotated in the token layout (contiguous rows), then split by head
        if rot is not None:
            c, s, perm, pairs = rot
            qk = rotate(qk, c[:, None, None], s[:, None, None], perm, pairs)
        q, k = qk.permute(2, 0, 3, 1, 4)
        v = qkv[:, :, 2].transpose(1, 2)
        if sizes is None or len(sizes) == 1:
            y = self._core(q, k, v)
        else:
            parts = zip(q.split(sizes, 2), k.split(sizes, 2), v.split(sizes, 2))
            y = torch.cat([vs if m == 1 else self._core(qs, ks, vs)
                           for (qs, ks, vs), m in zip(parts, sizes)], 2)  # fmt: skip
        return blk.out(y.transpose(1, 2).reshape(b, n, d))

    def _core(self, q, k, v):
        # eager: the fused kernel where it is the faster one on CPU; compiled: the two matmuls
        # with softmax and casts fused between them by inductor are faster still
        b, n = q.shape[0], q.shape[2]
        if self.fused and (n >= 32 or b == 1) and not torch.compiler.is_compiling():
            return F.scaled_dot_product_attention(q, k, v)
        return attention(q, k, v)  # the reference's: two matmuls on CPU, the fused kernel elsewhere


def cast(x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return x if x.dtype == dtype else x.to(dtype)


def rotate(x: torch.Tensor, c: torch.Tensor, s: torch.Tensor, perm, pairs: int):
    """``PyramidRope.apply`` as ``x * C + swap(x) * S`` in float32, back in x's dtype."""
    xf = cast(x, torch.float32)
    swapped = xf.roll(pairs, -1) if perm is None else xf[..., perm]
    return cast(xf * c + swapped * s, x.dtype)
