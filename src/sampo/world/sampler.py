"""The inference path of the scale-wise flow renderer: equation (11) integrated for one frame,
coarse to fine (the inner loop of Algorithm 2), restructured for speed.

It computes what :meth:`WorldModel.sample_next` computes, in the same order and the same dtypes
(float32, or the bfloat16 of autocast: matmuls in bf16, the residual stream, norms and softmax in
float32), and differs only in where the work is done:

- the renderer's weights are held in the inference dtype and prepacked once
  (:class:`~sampo.world.packed.PackedLinear`), instead of autocast casting them again for every
  rollout and the matmul library reordering them at every call;
- everything that depends on the flow time only (the time embedding, the adaLN modulation of every
  block and of the head) is computed for all the ODE steps of a scale in one batched call
  before the loop (a "time table"), not once per velocity evaluation;
- the rotary rotation of queries and keys is one call, and the block control energies (a
  training diagnostic) are not computed.

With bfloat16 the result is bit-identical to the reference path (the oneDNN kernels give the
same bits for any number of rows); with float32, MKL picks other kernels for a handful of rows
(the batched time table), so the two agree to float32 rounding (the tests state the bounds).
``fused=True`` (bf16 only) also lets oneDNN apply the MLP's GELU on the matmul accumulator (one
pass less, one rounding less) and uses ``scaled_dot_product_attention`` where that kernel is the
faster one on CPU (it keeps scores and weights in float32): close to, not bit-identical with, the
reference.
The crossattn baseline falls back to the reference path (:func:`supports`).
"""

from __future__ import annotations

import warnings
import weakref

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.layers import attention
from sampo.world.packed import PackedLinear
from sampo.world.world_model import NextFrame


def supports(model) -> bool:
    """True where this path covers the model's renderer (all but the crossattn baseline)."""
    return model.renderer.mode != "crossattn"


def _key(model) -> tuple:
    """Changes whenever a parameter is replaced or updated in place (optimiser steps)."""
    return tuple((p.data_ptr(), p._version) for p in model.renderer.parameters())


class _Acvf(nn.Module):
    def __init__(self, acvf, dtype: torch.dtype) -> None:
        super().__init__()
        self.eps = acvf.norm.eps
        self.register_buffer("rms_weight", acvf.norm.weight.detach().float().clone())
        self.w_o, self.mask_u = PackedLinear(acvf.w_o, dtype), PackedLinear(acvf.mask_u, dtype)
        self.mask_out = PackedLinear(acvf.mask_out, dtype)

    def forward(self, h: torch.Tensor, prep: dict, cd: torch.dtype) -> torch.Tensor:
        """``eta_s m ⊙ (g ⊙ Phi_s(u, ā))`` of eq. (13)-(15), as ``ACVF.forward``."""
        xf = _cast(h, torch.float32)
        u = xf * torch.rsqrt(xf.pow(2).mean(-1, keepdim=True) + self.eps)
        u = _cast(u * self.rms_weight, h.dtype)
        phi = self.w_o(_cast(u * _cast(prep["b"], u.dtype), cd))
        m = torch.sigmoid(self.mask_out(F.silu(self.mask_u(_cast(u, cd)) + prep["mask_h"])))
        return _cast(prep["eta"], phi.dtype) * m * (prep["g_tok"] * phi)


class _Block(nn.Module):
    def __init__(self, blk, dtype: torch.dtype) -> None:
        super().__init__()
        self.ada = PackedLinear(blk.ada, dtype)
        self.qkv, self.out = PackedLinear(blk.attn.qkv, dtype), PackedLinear(blk.attn.out, dtype)
        d = blk.attn.out.in_features
        self.v = PackedLinear(blk.attn.qkv, dtype, rows=slice(2 * d, 3 * d))  # one-token scales
        self.fc1, self.fc2 = PackedLinear(blk.mlp.fc1, dtype), PackedLinear(blk.mlp.fc2, dtype)
        self.eps1, self.eps2 = blk.norm1.eps, blk.norm2.eps
        self.heads = blk.attn.heads
        self.acvf = None if blk.acvf is None else _Acvf(blk.acvf, dtype)


class _VelocityNet(nn.Module):
    """The renderer's velocity network with held weights; its ``forward`` is what
    ``torch.compile`` compiles."""

    def __init__(self, r, dtype: torch.dtype, fused: bool) -> None:
        super().__init__()
        self.dtype, self.fused, self.rope = dtype, fused, r.rope
        self.x_proj = PackedLinear(r.x_proj, dtype)
        self.blocks = nn.ModuleList(_Block(b, dtype) for b in r.blocks)
        self.ada_out, self.drift_head = (
            PackedLinear(r.ada_out, dtype),
            PackedLinear(r.drift_head, dtype),
        )
        self.head_acvf = None if r.head_acvf is None else _Acvf(r.head_acvf, dtype)
        self.eps_out = r.norm_out.eps

    def forward(self, x_tau, context, rot, table, preps, head_prep):
        """``(v, v_drift, Delta v_ctrl)`` of one scale, each ``(B, C, H, W)`` float32, as
        :meth:`FlowRenderer.velocity` (``None`` for the parts a mode lacks)."""
        cd = self.dtype
        b, c, hh, ww = x_tau.shape
        h = self.x_proj(_cast(x_tau.flatten(2).transpose(1, 2).contiguous(), cd)) + context
        for i, blk in enumerate(self.blocks):
            sh1, sc1, g1, sh2, sc2, g2 = table["blocks"][i]
            a = F.layer_norm(h, h.shape[-1:], eps=blk.eps1) * sc1 + sh1
            h = h + g1 * self._attention(blk, _cast(a, cd), rot)
            a = _cast(F.layer_norm(h, h.shape[-1:], eps=blk.eps2) * sc2 + sh2, cd)
            if self.fused:
                hid = blk.fc1(a, fused_gelu=True)
            else:
                hid = F.gelu(blk.fc1(a), approximate="tanh")
            h = h + g2 * blk.fc2(hid)
            if blk.acvf is not None:
                h = h + blk.acvf(h, preps[i], cd)
        shift, scale = table["head"]
        a = F.layer_norm(h, h.shape[-1:], eps=self.eps_out) * scale + shift
        drift = self.drift_head(_cast(a, cd))
        control = None if self.head_acvf is None else self.head_acvf(h, head_prep, cd)
        v = drift if control is None else drift + control

        def as_map(t):
            return t.transpose(1, 2).reshape(b, c, hh, ww).float()

        if control is None:
            return as_map(v), None, None
        return as_map(v), as_map(drift), as_map(control)

    def _attention(self, blk: _Block, a: torch.Tensor, rot) -> torch.Tensor:
        """``SelfAttention`` without cache or segments: rotary q and k in one call, then
        :func:`sampo.world.layers.attention` (with ``fused``: SDPA where that is faster). A
        single token attends to itself with weight exactly 1: its output is its value (same
        bits)."""
        b, n, d = a.shape
        if n == 1:
            return blk.out(blk.v(a))
        qkv = blk.qkv(a).view(b, n, 3, blk.heads, d // blk.heads)
        qk = qkv[:, :, :2]  # rotated in the token layout (contiguous rows), then split by head
        if rot is not None:
            c, s, perm, pairs = rot
            qk = _rotate(qk, c[:, None, None], s[:, None, None], perm, pairs)
        q, k = qk.permute(2, 0, 3, 1, 4)
        v = qkv[:, :, 2].transpose(1, 2)
        # eager: the fused kernel where it is the faster one on CPU; compiled: the two matmuls
        # with softmax and casts fused between them by inductor are faster still
        if self.fused and (n >= 32 or b == 1) and not torch.compiler.is_compiling():
            y = F.scaled_dot_product_attention(q, k, v)
        else:
            y = attention(
                q, k, v
            )  # the reference's: two matmuls on CPU, the fused kernel elsewhere
        return blk.out(y.transpose(1, 2).reshape(b, n, d))


class FastSampler:
    """Held weights of ``model.renderer`` in ``dtype`` and the restructured ODE of one frame.
    Build it with :func:`sampler_for` (cached per model, rebuilt when its weights change).
    ``compile=True`` runs the velocity network through ``torch.compile`` (inductor, with weight
    freezing), one graph per token count and batch; where compiling fails it warns once and
    runs eagerly."""

    def __init__(self, model, dtype: torch.dtype, fused: bool = False, compile: bool = False):
        r = model.renderer
        self._model, self.renderer, self.dtype = weakref.ref(model), r, dtype
        self.net = _VelocityNet(r, dtype, fused and dtype == torch.bfloat16).eval()
        self.compile, self._compiled = compile, None
        self._rot: dict = {}
        self.key = _key(model)

    @property
    def model(self):
        return self._model()

    # ------------------------------------------------------------------ time table
    def time_table(self, plan, taus: torch.Tensor) -> list[dict]:
        """The flow-time-dependent inputs of every block and of the head for the ODE times
        ``taus (S,)``, computed in one batched call each: per time, per block
        ``(shift, 1 + scale, gate) x 2`` and the head's ``(shift, 1 + scale)``."""
        cd, s, net = self.dtype, taus.shape[0], self.net
        temb = self.renderer.time_emb(taus.view(s, 1).to(plan.cond.device))  # (S, 1, d)
        cond = F.silu(plan.cond.unsqueeze(0) + temb.unsqueeze(1)).to(cd)  # (S, B, 1, d)
        blocks = []
        for blk in net.blocks:
            sh1, sc1, g1, sh2, sc2, g2 = blk.ada(cond).chunk(6, dim=-1)
            blocks.append((sh1, 1 + sc1, g1, sh2, 1 + sc2, g2))
        shift, scale = net.ada_out(cond).chunk(2, dim=-1)
        head = (shift, 1 + scale)

        def at(parts, k):
            return tuple(p[k].contiguous() for p in parts)

        return [{"blocks": [at(t, k) for t in blocks], "head": at(head, k)} for k in range(s)]

    def rotation(self, plan):
        """The rotary tables of ``plan`` as ``(C, S, perm)``: ``rope.apply`` is
        ``x * C + x[..., perm] * S`` (``C = [cos, cos, 1]``, ``S = [-sin, sin, 0]``, ``perm``
        swapping the two rotated halves), the same products and sums in fewer calls."""
        if self.renderer.rope.mode == "none":
            return None
        cos, sin = plan.rotary
        key = (cos.data_ptr(), sin.data_ptr(), tuple(cos.shape))
        if key not in self._rot:
            n, p = cos.shape
            cfg = self.renderer.cfg
            rest = cfg.renderer_dim // cfg.renderer_heads - 2 * p
            one, zero = cos.new_ones(n, rest), cos.new_zeros(n, rest)
            c = torch.cat([cos, cos, one], -1)
            s = torch.cat([-sin, sin, zero], -1)
            perm = None  # rest == 0 (always with pairs = head_dim // 2): the swap is a roll
            if rest:
                perm = torch.cat(
                    [torch.arange(p, 2 * p), torch.arange(p), torch.arange(2 * p, 2 * p + rest)]
                )
                perm = perm.to(cos.device)
            self._rot[key] = (c, s, perm, p)
        return self._rot[key]

    def velocity(self, x_tau: torch.Tensor, plan, table: dict):
        preps = plan.act.get("blocks") or [None] * len(self.net.blocks)
        args = (x_tau, plan.context, self.rotation(plan), table, preps, plan.act.get("head"))
        if self.compile:
            out = self._run_compiled(args)
            if out is not None:
                return out
        return self.net(*args)

    def _run_compiled(self, args):
        try:
            if self._compiled is None:
                import torch._dynamo

                cfg = torch._dynamo.config
                for name in ("recompile_limit", "cache_size_limit"):
                    if hasattr(cfg, name):
                        setattr(cfg, name, max(getattr(cfg, name), 64))
                self._compiled = torch.compile(self.net, dynamic=False)
            import torch._inductor.config as inductor_config

            with inductor_config.patch(freezing=True):
                return self._compiled(*args)
        except Exception as exc:  # no compiler, unsupported build: fall back to eager
            msg = f"torch.compile of the renderer failed ({exc!r:.200}); running eagerly"
            warnings.warn(msg, stacklevel=2)
            self.compile = False
            return None

    # ------------------------------------------------------------------ one frame
    def sample_next(self, states, history, action, noise=None, generator=None, steps=None,
                    solver=None) -> NextFrame:  # fmt: skip
        """:meth:`WorldModel.sample_next` on this path (same arguments, same noise draws)."""
        model, cfg = self.model, self.model.cfg
        b, dev = states[0].shape[0], states[0].device
        out, drift, control = [], [], []
        for s, side in enumerate(cfg.scales):
            if noise is not None:
                x0 = noise[s].to(dev, torch.float32)
            else:
                x0 = torch.randn((b, cfg.latent_channels, side, side), generator=generator).to(dev)
            if cfg.sample_temperature != 1.0:
                x0 = cfg.sample_temperature * x0
            n = steps[s] if isinstance(steps, list) else steps
            x1, d, c = self._solve(x0, s, out, history[s], states[s], action, n, solver)
            out.append(model.from_flow(x1, history[s]))
            drift.append(d)
            control.append(c)
        has = drift[0] is not None
        return NextFrame(out, drift if has else None, control if has else None)

    def _solve(self, x0, scale, coarse, history, state, action, steps, solver):
        """``ode.solve`` of :meth:`WorldModel.sample_scale` with the time table."""
        model = self.model
        steps = steps or model.cfg.ode_steps[scale]
        solver = solver or model.cfg.ode_solver
        if steps < 1:
            raise ValueError(f"ODE steps must be >= 1, got {steps}")
        if solver not in ("euler", "heun"):
            raise ValueError(f"unknown ODE solver {solver!r} (euler | heun)")
        ctx = model.render_context(coarse, history, scale)
        plan = self.renderer.prepare([ctx], state.unsqueeze(1), action, [scale])
        dt = 1.0 / steps
        t1 = torch.tensor([k * dt for k in range(steps)], dtype=torch.float32)
        taus = t1 if solver == "euler" else torch.stack([t1, t1 + dt], 1).flatten()
        table = self.time_table(plan, taus)
        x, d_acc, c_acc = x0.float(), None, None
        with torch.autocast(x.device.type, enabled=False):
            for k in range(steps):
                if solver == "euler":
                    v, d, c = self.velocity(x, plan, table[k])
                    x = x + dt * v.float()
                    d_acc, c_acc = _acc(d_acc, d, dt), _acc(c_acc, c, dt)
                    continue
                v1, d1, c1 = self.velocity(x, plan, table[2 * k])
                v2, d2, c2 = self.velocity(x + dt * v1.float(), plan, table[2 * k + 1])
                x = x + 0.5 * dt * (v1.float() + v2.float())
                d_acc = _acc(_acc(d_acc, d1, 0.5 * dt), d2, 0.5 * dt)
                c_acc = _acc(_acc(c_acc, c1, 0.5 * dt), c2, 0.5 * dt)
        return x, d_acc, c_acc


def _cast(x: torch.Tensor, dtype: torch.dtype) -> torch.Tensor:
    return x if x.dtype == dtype else x.to(dtype)


def _rotate(x: torch.Tensor, c: torch.Tensor, s: torch.Tensor, perm, pairs: int):
    """``PyramidRope.apply`` as ``x * C + swap(x) * S`` in float32, back in x's dtype."""
    xf = _cast(x, torch.float32)
    swapped = xf.roll(pairs, -1) if perm is None else xf[..., perm]
    return _cast(xf * c + swapped * s, x.dtype)


def _acc(total, part, w):
    if part is None:
        return None
    return part * w if total is None else total + part * w


_SAMPLERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def sampler_for(
    model, dtype: torch.dtype, fused: bool = False, compile: bool = False
) -> FastSampler:
    """The model's :class:`FastSampler` for ``dtype``, cached per model (weakly: nothing is
    attached to the model, which stays picklable) and rebuilt when a renderer parameter changed
    since it was built."""
    cache = _SAMPLERS.setdefault(model, {})
    key = (dtype, fused, compile)
    sampler = cache.get(key)
    if sampler is None or sampler.key != _key(model):
        sampler = cache[key] = FastSampler(model, dtype, fused, compile)
    return sampler
