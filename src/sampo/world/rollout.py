"""Action-conditioned rollout, Algorithm 2 of the paper, batched over candidate action sequences.

Encode the context (or take its latents), feed it to the planner frame by frame through its
key/value cache, then for each action: predict the scale states, generate the next latent
pyramid coarse to fine with the ODE solver, append it to the history (one new planner block per
step), and at the end decode. A context of batch 1 with N action sequences is encoded and
planned once and shared by all N candidates (model-predictive control). Inference runs under
bfloat16 autocast where the processor has fast bf16 matmul (``inference_dtype=auto``); the ODE
state stays in float32. Each frame is sampled on the fast path of :mod:`sampo.world.sampler`
(the same numbers as :meth:`WorldModel.sample_next`, in less time; docs/speed.md); frames
guided by optical-flow rectification (Sec. III-E, off by default) on the reference path.
"""

from __future__ import annotations

import contextlib
from dataclasses import dataclass

import numpy as np
import torch
from tqdm import tqdm

from sampo.core.precision import bf16_supported
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world.config import check_ode_steps
from sampo.world.sampler import next_frame_fn


@dataclass
class RolloutOutput:
    latents: list[torch.Tensor]  # [(N, H, C, H_s, W_s)] generated z_{Tc+1..Tc+H}
    frames: torch.Tensor | None  # (N, H, 3, H_img, W_img) float in [0, 1], with a tokenizer
    drift: list[torch.Tensor] | None  # [(N, H, C, H_s, W_s)] int v_drift dtau (ACVF only)
    control: list[torch.Tensor] | None  # [(N, H, C, H_s, W_s)] int Delta v_ctrl dtau (ACVF)
    rewards: torch.Tensor | None = None  # (N, H) from the reward head
    success: torch.Tensor | None = None  # (N, H) probabilities from the success head
    proprio: torch.Tensor | None = None  # (N, H, P) from the proprioception head


def fast_bf16_available(device: torch.device) -> bool:
    """True where bfloat16 matmul is fast: CUDA with bf16 support, or a CPU with bf16 matrix
    units (Intel AMX tiles or AVX512-BF16, :func:`sampo.core.precision.bf16_supported`, the
    rule training's ``precision=auto`` reads). A CPU that only emulates bf16 (AVX2, AVX-512
    without BF16) stays in float32; any other device is False."""
    return bf16_supported(device.type)


def resolve_dtype(dtype: str, device: torch.device) -> torch.dtype:
    """``auto | float32 | bfloat16`` -> the torch dtype of the matmuls on ``device``."""
    if dtype == "auto":
        dtype = "bfloat16" if fast_bf16_available(device) else "float32"
    if dtype not in ("float32", "bfloat16"):
        raise ValueError(f"dtype: must be auto | float32 | bfloat16, got {dtype!r}")
    return torch.float32 if dtype == "float32" else torch.bfloat16


def inference_autocast(dtype: str, device: torch.device):
    """The autocast context for ``dtype`` (auto | float32 | bfloat16) on ``device``."""
    if resolve_dtype(dtype, device) == torch.float32:
        return contextlib.nullcontext()
    return torch.autocast(device_type=device.type, dtype=torch.bfloat16)


def encode_context(model, context, tokenizer) -> list[torch.Tensor]:
    """Context frames ``uint8 (B, Tc, H, W, 3)`` (with a tokenizer) or latents -> pyramid."""
    if isinstance(context, (list, tuple)):
        return [z.float() for z in context]
    if tokenizer is None:
        raise ValueError("context: frames need a tokenizer (or pass the latent pyramid instead)")
    frames = torch.as_tensor(np.asarray(context)) if isinstance(context, np.ndarray) else context
    if frames.dim() != 5:
        raise ValueError(f"context: frames must be (B, Tc, H, W, 3), got {tuple(frames.shape)}")
    b, tc = frames.shape[:2]
    with torch.no_grad():
        f0 = tokenizer.encode(frames.reshape(b * tc, *frames.shape[2:]))
    f0 = torch.as_tensor(f0).float().to(next(model.parameters()).device)
    return build_pyramid(f0.reshape(b, tc, *f0.shape[1:]), model.cfg.scales)


def rollout_inputs(model, b: int, tc: int, actions, horizon, context_actions, seed, generator):
    """The checked plan of a rollout from a context of batch ``b`` and ``tc`` frames, on the
    model's device: ``(n, horizon, actions, context_actions, generator)``, where an
    action-conditioned model takes ``n`` and ``horizon`` from ``ā (N, H, A)`` and an action-free
    one gets ``n = b`` and no actions; ``generator`` is made from ``seed`` when not given."""
    dev = next(model.parameters()).device
    if model.cfg.action_conditioned:
        if actions is None or actions.dim() != 3:
            raise ValueError("actions: an action-conditioned rollout needs ā of shape (N, H, A)")
        n, horizon = actions.shape[:2]
        model.check_actions(actions, (n, horizon))
        actions = actions.float().to(dev)
        if tc > 1:
            model.check_actions(context_actions, (b, tc - 1), "context_actions")
            context_actions = context_actions.float().to(dev)
    else:
        if horizon is None:
            raise ValueError("horizon: an action-free rollout needs the number of frames")
        n, actions, context_actions = b, None, None
    if b != n and b != 1:
        raise ValueError(f"context batch {b} must be 1 or equal the number of plans {n}")
    if generator is None and seed is not None:
        generator = torch.Generator().manual_seed(seed)
    return n, horizon, actions, context_actions, generator


def plan_context(model, cache, z_ctx: list[torch.Tensor], context_actions: torch.Tensor | None):
    """Feed the context ``[(B, Tc, C, s, s)]`` to the planner frame by frame through its
    key/value ``cache`` (with the actions between the frames ``(B, Tc-1, A)``, or None):
    returns the states for the next frame and the cache."""
    states = None
    for i in range(z_ctx[0].shape[1]):
        prev = None if (i == 0 or context_actions is None) else context_actions[:, i - 1]
        states, cache = model.planner.step(cache, [z[:, i] for z in z_ctx], prev)
    return states, cache


def decode_latents(tokenizer, latents: list[torch.Tensor], cast=None) -> torch.Tensor:
    """The frames ``(N, H, 3, H_img, W_img)`` float of generated latents ``[(N, H, C, s, s)]``
    (the finest scale is f^0), decoded under the context ``cast`` (default: none)."""
    n, horizon = latents[-1].shape[:2]
    with torch.no_grad(), cast or contextlib.nullcontext():
        frames = torch.as_tensor(tokenizer.decode(latents[-1].flatten(0, 1))).float()
    return frames.reshape(n, horizon, *frames.shape[1:])


def checked_steps(steps, cfg) -> list[int] | int | None:
    """``steps`` of :func:`rollout`: None (the model's), one count >= 1 for every scale, or a
    list with one count per scale (``check_ode_steps``)."""
    if steps is None or (isinstance(steps, int) and not isinstance(steps, bool) and steps >= 1):
        return steps
    if isinstance(steps, (list, tuple)):
        check_ode_steps(list(steps), cfg, "steps")
        return list(steps)
    raise ValueError(f"steps: an integer >= 1 or one per scale, got {steps!r}")


@torch.no_grad()
def rollout(
    model,
    context,
    actions: torch.Tensor | None,
    *,
    horizon: int | None = None,
    context_actions: torch.Tensor | None = None,
    tokenizer=None,
    steps: list[int] | int | None = None,
    solver: str | None = None,
    seed: int | None = None,
    generator: torch.Generator | None = None,
    shared_noise: bool = False,
    return_velocities: bool = False,
    decode: bool = True,
    dtype: str | None = None,
    incremental: bool = True,
    fast: bool = True,
    compile: bool = False,
    fused: bool = False,
    pack: bool = True,
    progress: bool = False,
) -> RolloutOutput:
    """Algorithm 2.

    ``context``: frames ``uint8 (B, Tc, H, W, 3)`` with ``tokenizer``, or the latent pyramid
    ``[(B, Tc, C, H_s, W_s)]``. ``actions``: centred plan ``ā (N, H, A)``; with B == 1 and N > 1
    the context is shared by the N candidates (``shared_noise`` also shares the sampling noise:
    common random numbers for ranking). ``context_actions`` ``(B, Tc-1, A)``: the actions between
    context frames (required when Tc > 1 and the model is action-conditioned). Action-free
    models take ``actions=None`` and ``horizon``. ``seed`` / ``generator`` make the noise
    reproducible. ``incremental=False`` recomputes the planner over the whole history at every
    step (a check of the cache). ``fast`` (default) samples each frame on the restructured path of
    :mod:`sampo.world.sampler` (held, prepacked weights; flow-time tables), which computes the
    same numbers (bit-identical in bf16 where the CPU's bf16 kernels allow, to float32 rounding in
    float32); ``fast=False`` runs
    the reference :meth:`WorldModel.sample_next`. ``pack`` (default) integrates the scales of a
    frame in shared loops where none reads another (``coarse_condition = "none"``,
    :mod:`sampo.world.scale_packing`): to float32 rounding in float32, to bf16 rounding in bf16
    (the matmuls see other row counts), not bit for bit. On the fast path, ``compile`` runs the
    renderer's velocity network through ``torch.compile`` (one compilation per scale and batch
    size, so it pays off over many rollouts) and ``fused`` (bf16) fuses the MLP's GELU into its
    matmul, uses the fused attention kernel and decodes in the inference dtype; both agree with
    the reference to bf16 rounding, not bit for bit. The tokenizer needs
    ``encode(uint8 (N, H, W, 3)) -> f0`` and ``decode(f0 (N, C, h, w)) -> (N, 3, H, W)``.
    """
    cfg = model.cfg
    steps = checked_steps(steps, cfg)
    was_training = model.training
    model.eval()
    dev = next(model.parameters()).device
    z_ctx = encode_context(model, context, tokenizer)
    model.check_latents(z_ctx, "context")
    b, tc = z_ctx[0].shape[:2]
    n, horizon, actions, context_actions, generator = rollout_inputs(
        model, b, tc, actions, horizon, context_actions, seed, generator
    )

    dtype = dtype or cfg.inference_dtype
    sample_next = next_frame_fn(model, resolve_dtype(dtype, dev), fast, fused, compile, pack)
    with inference_autocast(dtype, dev):
        # ---- encode and plan the context once (batch b)
        states, cache = plan_context(model, model.init_cache(), z_ctx, context_actions)
        hist = [[z[:, i] for i in range(max(0, tc - cfg.renderer_history), tc)] for z in z_ctx]
        if b != n:  # share the context across the candidates
            cache = cache.expand(n)
            states = [h.expand(n, -1) for h in states]
            hist = [[f.expand(n, *f.shape[1:]) for f in fr] for fr in hist]
        full = [[z[:, i].expand(n, *z.shape[2:]) for i in range(tc)] for z in z_ctx]
        past_actions = [] if context_actions is None else [
            context_actions[:, i].expand(n, -1) for i in range(tc - 1)
        ]  # fmt: skip

        gen, drifts, controls, used_states = [], [], [], []
        for k in tqdm(range(horizon), desc="rollout", disable=not progress):
            a = None if actions is None else actions[:, k]
            noise = None
            if shared_noise:
                noise = [
                    torch.randn((1, cfg.latent_channels, s, s), generator=generator).expand(
                        n, -1, -1, -1
                    )
                    for s in cfg.scales
                ]
            hwin = [model.history_frames(fr) for fr in hist]
            guide = None
            if cfg.rectification and len(full[0]) >= 2:  # Sec. III-E, off by default
                guide = _rectification_targets(model, full, tokenizer)
            if guide is None:  # the fast path (or the reference, per ``fast``)
                nxt = sample_next(states, hwin, a, noise=noise, generator=generator,
                                  steps=steps, solver=solver)  # fmt: skip
            else:  # rectification guides the reference sampler only
                nxt = model.sample_next(states, hwin, a, noise=noise, generator=generator,
                                        steps=steps, solver=solver, guide=guide)  # fmt: skip
            gen.append(nxt.latents)
            used_states.append([h.float() for h in states])
            drifts.append(nxt.drift)
            controls.append(nxt.control)
            for s in range(cfg.num_scales):
                hist[s] = (hist[s] + [nxt.latents[s]])[-cfg.renderer_history :]
                full[s].append(nxt.latents[s])
            if a is not None:
                past_actions.append(a)
            if k + 1 < horizon:
                if incremental:
                    states, cache = model.planner.step(cache, nxt.latents, a)
                else:
                    states = _recompute_states(model, full, past_actions)

    latents = [torch.stack([g[s] for g in gen], dim=1) for s in range(cfg.num_scales)]
    out = RolloutOutput(latents, None, None, None)
    if return_velocities and drifts[0] is not None:
        out.drift = [torch.stack([d[s] for d in drifts], 1) for s in range(cfg.num_scales)]
        out.control = [torch.stack([c[s] for c in controls], 1) for s in range(cfg.num_scales)]
    if decode and tokenizer is not None:
        # the reference decodes in float32; fused (bf16 fast-math) decodes in the inference dtype
        cast = inference_autocast(dtype, dev) if fast and fused else None
        out.frames = decode_latents(tokenizer, latents, cast)
    used = [torch.stack([u[s] for u in used_states], 1) for s in range(cfg.num_scales)]
    _heads(model, out, used, actions)
    model.train(was_training)
    return out


def _rectification_targets(model, full, tokenizer) -> list[torch.Tensor]:
    """The warped previous latent of every scale from the last two frames of the history."""
    from sampo.world.rectification import frame_tokenizer, warped_targets

    prev, cur = [fr[-2] for fr in full], [fr[-1] for fr in full]
    tok = frame_tokenizer(model, tokenizer)
    return warped_targets(prev, cur, tok, model.cfg.rectification_flow)


def _recompute_states(model, full, past_actions) -> list[torch.Tensor]:
    lat = [torch.stack(fr, dim=1) for fr in full]  # (N, T, ...)
    acts = torch.stack(past_actions, dim=1) if past_actions else None
    return [h[:, -1] for h in model.planner(lat, acts)]


def _heads(model, out: RolloutOutput, states, actions) -> None:
    heads = model.heads
    z = [x.float() for x in out.latents]
    if heads.reward is not None:
        out.rewards = heads.reward(z)
    if heads.success is not None:
        out.success = torch.sigmoid(heads.success(z))
    if heads.proprio is not None:  # Q(z^_{t+1}, h_{t+1}, a_t) with the states used per step
        out.proprio = heads.proprio(z, states, actions)
