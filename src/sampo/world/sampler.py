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
- the rotary rotation of queries and keys is one call; a one-token scale computes only the
  values of its attention (a token attends to itself with weight exactly 1); the block control
  energies (a training diagnostic) are not computed. The network on held weights is
  :class:`~sampo.world.velocity_net.VelocityNet`.

With bfloat16 the result is bit-identical to the reference path where the CPU's bf16 kernels give
the same bits for any number of rows (AMX and AVX2-only CPUs, measured; on other AVX-512 CPUs,
with emulated bf16 or with avx512_bf16 on a Zen-class EPYC, oneDNN rounds by shape and thread
count, so there the two agree to bf16 rounding); with float32, MKL picks other kernels for a
handful of rows (the batched time table), so the two agree to float32 rounding (the tests state
the bounds).
``fused=True`` (bf16 only) also lets oneDNN apply the MLP's GELU on the matmul accumulator (one
pass less, one rounding less) and uses ``scaled_dot_product_attention`` where that kernel is the
faster one on CPU (it keeps scores and weights in float32): close to, not bit-identical with, the
reference.
The crossattn baseline falls back to the reference path (:func:`supports`). Where no scale reads
another (``coarse_condition = "none"``) the scales of a frame are integrated together
(:mod:`sampo.world.scale_packing`, ``pack=True`` by default): to float32 / bf16 rounding of the
one-scale-at-a-time path, not bit for bit.
"""

from __future__ import annotations

import weakref

import torch
import torch.nn.functional as F

from sampo.world import ode
from sampo.world.compiled_net import CompiledNet
from sampo.world.scale_packing import packable, sample_packed
from sampo.world.velocity_net import VelocityNet
from sampo.world.world_model import NextFrame, guided_velocity, initial_noise


def supports(model) -> bool:
    """True where this path covers the model's renderer (all but the crossattn baseline)."""
    return model.renderer.mode != "crossattn"


def _key(model) -> tuple:
    """Changes whenever a parameter is replaced or updated in place (optimiser steps)."""
    return tuple((p.data_ptr(), p._version) for p in model.renderer.parameters())


class FastSampler:
    """Held weights of ``model.renderer`` in ``dtype`` and the restructured ODE of one frame.
    Build it with :func:`sampler_for` (cached per model, rebuilt when its weights change).
    ``compile=True`` runs the velocity network through ``torch.compile`` (inductor, with weight
    freezing; :class:`~sampo.world.compiled_net.CompiledNet`), one graph per token count and
    batch; where compiling fails it warns once and runs eagerly."""

    def __init__(self, model, dtype: torch.dtype, fused: bool = False, compile: bool = False,
                 pack: bool = True):  # fmt: skip
        r = model.renderer
        self.pack = pack  # scale packing where the model allows it (sampo.world.scale_packing)
        self._model, self.renderer, self.dtype = weakref.ref(model), r, dtype
        self.net = VelocityNet(r, dtype, fused and dtype == torch.bfloat16).eval()
        self.compile, self._compiled = compile, CompiledNet(self.net) if compile else None
        self._rot: dict = {}
        self.key = _key(model)

    @property
    def model(self):
        return self._model()

    # ------------------------------------------------------------------ time table
    def time_table(self, plan, taus: torch.Tensor) -> list[torch.Tensor]:
        """The flow-time-dependent inputs of every block and of the head for the ODE times
        ``taus (S,)``, one batched call per block: per time one tensor ``(B, n, 6 L d + 2 d)``
        holding, block after block, ``(shift, 1 + scale, gate) x 2``, then the head's
        ``(shift, 1 + scale)`` (:func:`~sampo.world.velocity_net.table_parts`). One tensor, not
        ``6 L + 2``, so that a compiled call guards one input instead of dozens."""
        cd, s, net = self.dtype, taus.shape[0], self.net
        temb = self.renderer.time_emb(taus.view(s, 1).to(plan.cond.device))  # (S, 1, d)
        cond = F.silu(plan.cond.unsqueeze(0) + temb.unsqueeze(1)).to(cd)  # (S, B, n, d)
        parts = []
        for lin, scales in [(blk.ada, (1, 4)) for blk in net.blocks] + [(net.ada_out, (1,))]:
            y = lin(cond)  # (S, B, n, k d)
            chunks = y.unflatten(-1, (-1, cond.shape[-1]))
            for i in scales:
                chunks[..., i, :] += 1  # the adaLN scale enters as 1 + scale
            parts.append(y)
        table = torch.cat(parts, -1)
        return [table[k] for k in range(s)]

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

    def velocity(self, x_tau: torch.Tensor, plan, table: torch.Tensor, packed=None):
        preps = plan.act.get("blocks") or [None] * len(self.net.blocks)
        head = plan.act.get("head")
        args = (x_tau, plan.context, self.rotation(plan), table, preps, head, packed)
        if self.compile:
            out = self._compiled(args)
            if out is not None:
                return out
            self.compile = False  # compiling failed (warned once): eager from now on
        return self.net(*args)

    # ------------------------------------------------------------------ one frame
    def sample_next(self, states, history, action, noise=None, generator=None, steps=None,
                    solver=None) -> NextFrame:  # fmt: skip
        """:meth:`WorldModel.sample_next` on this path (same arguments, same noise draws); the
        scales of a :func:`~sampo.world.scale_packing.packable` model in shared loops."""
        if self.pack and packable(self.model):
            return sample_packed(self, states, history, action, noise, generator, steps, solver)
        model, cfg = self.model, self.model.cfg
        b, dev = states[0].shape[0], states[0].device
        out, drift, control = [], [], []
        fine = history[-1][:, -1]  # z_t^S (coarse_fine_context)
        for s in range(len(cfg.scales)):
            x0 = initial_noise(cfg, s, b, dev, noise, generator)
            n = steps[s] if isinstance(steps, list) else steps
            x1, d, c = self._solve(x0, s, out, history[s], states[s], action, n, solver, fine)
            out.append(model.from_flow(x1, history[s]))
            drift.append(d)
            control.append(c)
        has = drift[0] is not None
        return NextFrame(out, drift if has else None, control if has else None)

    def _solve(self, x0, scale, coarse, history, state, action, steps, solver, fine=None):
        """``ode.solve`` of :meth:`WorldModel.sample_scale` with the time table."""
        model = self.model
        steps = steps or model.cfg.ode_steps[scale]
        solver = solver or model.cfg.ode_solver
        ctx = model.render_context(coarse, history, scale, fine)
        plan = self.renderer.prepare([ctx], state.unsqueeze(1), action, [scale])
        taus = ode.flow_times(steps, solver)
        table = self.time_table(plan, taus)
        null = model.guidance_plan(ctx, state, action, scale)  # action guidance (off at w = 1)
        null_table = None if null is None else self.time_table(null, taus)
        w = model.cfg.action_guidance
        rows = iter(range(len(taus)))

        def field(x, tau):  # ode.solve evaluates at the table's times, in its order
            i = next(rows)
            v, d, c = self.velocity(x, plan, table[i])
            if null is not None:
                v = guided_velocity(v, self.velocity(x, null, null_table[i])[0], w)
            return v, d, c

        with torch.autocast(x0.device.type, enabled=False):
            r = ode.solve(field, x0, steps, solver)
        return r.x1, r.drift, r.control


_SAMPLERS: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()


def sampler_for(
    model, dtype: torch.dtype, fused: bool = False, compile: bool = False, pack: bool = True
) -> FastSampler:
    """The model's :class:`FastSampler` for ``dtype``, cached per model (weakly: nothing is
    attached to the model, which stays picklable) and rebuilt when a renderer parameter changed
    since it was built."""
    cache = _SAMPLERS.setdefault(model, {})
    key = (dtype, fused, compile, pack)
    sampler = cache.get(key)
    if sampler is None or sampler.key != _key(model):
        sampler = cache[key] = FastSampler(model, dtype, fused, compile, pack)
    return sampler


def next_frame_fn(model, dtype: torch.dtype, fast: bool = True, fused: bool = False,
                  compile: bool = False, pack: bool = True):  # fmt: skip
    """The ``sample_next`` of one frame that rollouts and steppers call: this path's (held
    weights in ``dtype``; ``pack``: scale packing where the model allows it) where ``fast`` and
    it covers the model (:func:`supports`), else the reference :meth:`WorldModel.sample_next`.
    Same arguments (no rectification ``guide``)."""
    if fast and supports(model):
        return sampler_for(model, dtype, fused=fused, compile=compile, pack=pack).sample_next
    return model.sample_next
