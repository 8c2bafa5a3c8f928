"""Action-conditioned rollout of the SAMPO baseline, with the arguments and the output of
``sampo.world.rollout.rollout`` (Algorithm 2), so that checks, evaluation and control take either
model.

Context frames (or their latent pyramids) are planned once through the planner's key/value cache;
the motion prompt is computed once from the context (frames decoded from its latents, as in
training) and conditions every step; each step samples the tokens of the next frame coarse to
fine (:meth:`SampoModel.sample_next`), appends the embedded frame to the history and advances
the planner by one block. Sampling noise is Gumbel noise drawn from ``seed`` / ``generator``, one
uniform per token and code, so a seed fixes it whatever the actions (``shared_noise``: the same
for all candidates). Optical-flow rectification (``model.rectification``) biases the logits
toward the warped previous latent (:mod:`sampo.world.rectification`); off, it is never called.
"""

from __future__ import annotations

import torch
from tqdm import tqdm

from sampo.world.optical_flow import to_gray
from sampo.world.planner import PlannerCache
from sampo.world.rectification import decode_frames, frame_tokenizer, warped_targets
from sampo.world.rollout import (
    RolloutOutput,
    decode_latents,
    encode_context,
    inference_autocast,
    plan_context,
    rollout_inputs,
)
from sampo.world.sampo.motion import motion_prompts


def context_prompts(model, z_ctx: list[torch.Tensor], tokenizer) -> torch.Tensor | None:
    """Motion-prompt features ``(B, P, FEATURES)`` of a context pyramid ``[(B, Tc, C, s, s)]``."""
    cfg = model.cfg
    if not cfg.motion_prompts:
        return None
    tok = frame_tokenizer(model, tokenizer)
    if tok is None:
        raise ValueError(
            "motion prompts need the context frames: pass tokenizer= or attach one "
            "(sampo.world.rectification.attach_tokenizer; from_pretrained attaches the bundled one)"
        )
    b, tc = z_ctx[-1].shape[:2]
    frames = decode_frames(tok, z_ctx[-1].flatten(0, 1))  # (B Tc, 3, H, W)
    gray = to_gray(frames).reshape(b, tc, *frames.shape[-2:])
    return motion_prompts(gray, cfg.motion_points, cfg.motion_grid, cfg.motion_flow)


def _uniforms(cfg, n: int, shared: bool, generator) -> list[torch.Tensor]:
    rows = 1 if shared else n
    out = []
    for s in cfg.scales:
        u = torch.rand((rows, s * s, cfg.codebook_size), generator=generator)
        out.append(u.expand(n, -1, -1) if shared else u)
    return out


@torch.no_grad()
def rollout(
    model,
    context,
    actions: torch.Tensor | None,
    *,
    horizon: int | None = None,
    context_actions: torch.Tensor | None = None,
    tokenizer=None,
    steps=None,  # ODE steps of SAMPO++; unused here
    solver=None,  # unused here
    seed: int | None = None,
    generator: torch.Generator | None = None,
    shared_noise: bool = False,
    return_velocities: bool = False,  # no velocity field: drift / control stay None
    decode: bool = True,
    dtype: str | None = None,
    incremental: bool = True,
    fast: bool = True,  # SAMPO++'s flow-renderer inference path (sampo.world.sampler); unused
    compile: bool = False,  # unused here
    fused: bool = False,  # unused here
    pack: bool = True,  # SAMPO++'s scale packing (sampo.world.scale_packing); unused here
    progress: bool = False,
) -> RolloutOutput:
    """``sampo.world.rollout.rollout`` for :class:`SampoModel` (same arguments and output)."""
    cfg = model.cfg
    was_training = model.training
    model.eval()
    dev = next(model.parameters()).device
    z_ctx = encode_context(model, context, tokenizer)
    model.check_latents(z_ctx, "context")
    z_ctx = [z.to(dev) for z in z_ctx]
    b, tc = z_ctx[0].shape[:2]
    n, horizon, actions, context_actions, generator = rollout_inputs(
        model, b, tc, actions, horizon, context_actions, seed, generator
    )
    feats = context_prompts(model, z_ctx, tokenizer)

    with inference_autocast(dtype or cfg.inference_dtype, dev):
        states, cache = plan_context(model, PlannerCache(), z_ctx, context_actions)
        state = states[0]
        prompts = None if feats is None else model.prompt_tokens(feats.to(dev))
        full = [[z[:, i] for i in range(tc)] for z in z_ctx]
        if b != n:  # share the context across the candidates
            cache = cache.expand(n)
            state = state.expand(n, -1)
            prompts = None if prompts is None else prompts.expand(n, -1, -1)
            full = [[f.expand(n, *f.shape[1:]) for f in fr] for fr in full]
        past_actions = [] if context_actions is None else [
            context_actions[:, i].expand(n, -1) for i in range(tc - 1)
        ]  # fmt: skip

        gen_tokens, gen = [], []
        for k in tqdm(range(horizon), desc="rollout", disable=not progress):
            a = None if actions is None else actions[:, k]
            hist = [model.history_frames(fr) for fr in full]
            guide = None
            if cfg.rectification and len(full[0]) >= 2:  # Sec. III-E, off by default
                tok = frame_tokenizer(model, tokenizer)
                prev, cur = [fr[-2] for fr in full], [fr[-1] for fr in full]
                guide = warped_targets(prev, cur, tok, cfg.rectification_flow)[-1]
            u = _uniforms(cfg, n, shared_noise, generator) if cfg.sample_temperature > 0 else None
            nxt = model.sample_next(state, hist, a, prompts, u, guide)
            gen.append(nxt.latents)
            gen_tokens.append(nxt.tokens)
            for s in range(cfg.num_scales):
                full[s].append(nxt.latents[s])
            if a is not None:
                past_actions.append(a)
            if k + 1 < horizon:
                if incremental:
                    states, cache = model.planner.step(cache, nxt.latents, a)
                    state = states[0]
                else:
                    lat = [torch.stack(fr, dim=1) for fr in full]
                    acts = torch.stack(past_actions, dim=1) if past_actions else None
                    state = model.planner(lat, acts)[0][:, -1]

    latents = [torch.stack([g[s] for g in gen], dim=1).float() for s in range(cfg.num_scales)]
    out = RolloutOutput(latents, None, None, None)
    if decode and tokenizer is not None:
        out.frames = decode_latents(tokenizer, latents)
    model.train(was_training)
    return out
