"""Optional optical-flow rectification at inference (paper section III-E) for both models: off it
is never called and sampling is unchanged bit for bit; its target is the previous latent warped
by the flow of the last two frames; on at full strength each model lands on that target."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch

import sampo.world.rollout as sampo_pp_rollout
import sampo.world.sampo.rollout as sampo_rollout
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world.planner import PlannerCache
from sampo.world.rectification import attach_tokenizer, warped_targets
from tests.world.test_sampo_baseline import tiny_sampo
from tests.world.testkit import PoolTokenizer, actions, bf16_agree, perturb, tiny_model

TC, HORIZON = 2, 3


def _texture_frames(steps: int, shift: int = 8) -> np.ndarray:
    """A smooth texture moved right by ``shift`` px per frame: ``(steps, 64, 64, 3)`` uint8."""
    rng = np.random.default_rng(1)
    big = cv2.GaussianBlur((rng.random((64, 64 + shift * steps, 3)) * 255).astype(np.float32),
                           (0, 0), 3)  # fmt: skip
    big = (big - big.min()) / (big.max() - big.min()) * 255
    return np.stack([big[:, shift * (steps - t) : shift * (steps - t) + 64] for t in range(steps)])


def _context(tok, steps: int = TC):
    f0 = tok.encode(_texture_frames(steps + 1)).float()  # (steps + 1, 4, 8, 8)
    return [z.unsqueeze(0) for z in build_pyramid(f0, [1, 2, 4, 8])]  # [(1, T, C, s, s)]


def _forbid(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("rectification ran while it is off")

    monkeypatch.setattr(sampo_pp_rollout, "_rectification_targets", boom)
    monkeypatch.setattr(sampo_rollout, "warped_targets", boom)


def test_the_target_is_the_previous_latent_moved_by_the_flow():
    tok = PoolTokenizer()
    z = _context(tok, steps=2)  # frames 0, 1, 2: one latent cell of motion per step
    prev, cur, nxt = ([s[:, t] for s in z] for t in range(3))
    w = warped_targets(prev, cur, tok)
    inner = (slice(None), slice(None), slice(None), slice(2, 8))  # what enters from the left
    err_w = (w[-1] - nxt[-1])[inner].abs().mean()
    err_copy = (cur[-1] - nxt[-1])[inner].abs().mean()
    assert err_w < 0.2 * err_copy, (float(err_w), float(err_copy))


def _sampo_pp(**over):
    model = perturb(tiny_model(seed=3, **over), seed=4).eval()
    attach_tokenizer(model, PoolTokenizer())
    return model


def _reference_rollout(model, ctx, ctx_act, plan, seed):
    """Algorithm 2 step by step through the model's public parts (no rectification anywhere)."""
    gen = torch.Generator().manual_seed(seed)
    cache = PlannerCache()
    for i in range(TC):
        prev = None if i == 0 else ctx_act[:, i - 1]
        states, cache = model.planner.step(cache, [z[:, i] for z in ctx], prev)
    hist = [[z[:, i] for i in range(TC)][-model.cfg.renderer_history :] for z in ctx]
    out = []
    for k in range(plan.shape[1]):
        nxt = model.sample_next(states, [model.history_frames(h) for h in hist], plan[:, k],
                                generator=gen)  # fmt: skip
        out.append(nxt.latents)
        hist = [(h + [x])[-model.cfg.renderer_history :] for h, x in zip(hist, nxt.latents)]
        states, cache = model.planner.step(cache, nxt.latents, plan[:, k])
    return [torch.stack([o[s] for o in out], 1) for s in range(len(ctx))]


def test_sampo_pp_off_is_bit_for_bit_the_plain_algorithm(monkeypatch):
    model = _sampo_pp()
    tok = PoolTokenizer()
    ctx = [z[:, :TC] for z in _context(tok)]
    ctx_act, plan = actions(1, TC - 1, seed=2), actions(1, HORIZON, seed=3)
    # the reference path (fast=False) is the plain algorithm bit for bit; the default fast path
    # of sampo.world.sampler agrees with it to float32 rounding (tests/world/test_sampler.py)
    plain = model.rollout(ctx, plan, context_actions=ctx_act, seed=11, fast=False).latents
    ref = _reference_rollout(model, ctx, ctx_act, plan, seed=11)
    assert all(torch.equal(a, b) for a, b in zip(plain, ref))
    fast = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    _forbid(monkeypatch)
    model.cfg.rectification_strength = 0.9  # ignored while rectification is off
    again = model.rollout(ctx, plan, context_actions=ctx_act, seed=11, fast=False).latents
    assert all(torch.equal(a, b) for a, b in zip(plain, again))
    again = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    assert all(torch.equal(a, b) for a, b in zip(fast, again))


def test_sampo_pp_rectified_frames_take_the_reference_path_the_others_the_fast_one():
    """With a one-frame context the first frame has no flow to follow (the fast path samples
    it), the later ones are guided (the reference path): in bf16, where the fast path is
    bit-identical (``BF16_EXACT``), the rollout is the reference rollout bit for bit, and it is
    rectified."""
    model = _sampo_pp()
    tok = PoolTokenizer()
    ctx = [z[:, :1] for z in _context(tok)]
    plan = actions(2, HORIZON, seed=3)
    kw = dict(context_actions=None, seed=11, dtype="bfloat16")
    plain = model.rollout(ctx, plan, **kw).latents
    model.cfg.rectification, model.cfg.rectification_strength = True, 0.5
    fast = model.rollout(ctx, plan, **kw).latents
    ref = model.rollout(ctx, plan, fast=False, **kw).latents
    assert bf16_agree(ref, fast)
    assert torch.equal(fast[-1][:, 0], plain[-1][:, 0])  # frame 1: nothing to rectify yet
    assert not torch.equal(fast[-1][:, 1:], plain[-1][:, 1:])  # frames 2, 3: rectified


def test_sampo_pp_full_strength_lands_on_the_warped_latent():
    model = _sampo_pp()
    tok = PoolTokenizer()
    ctx = [z[:, :TC] for z in _context(tok)]
    ctx_act, plan = actions(1, TC - 1, seed=2), actions(1, 1, seed=3)
    plain = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    model.cfg.rectification, model.cfg.rectification_strength = True, 1.0
    full = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    w = warped_targets([z[:, 0] for z in ctx], [z[:, 1] for z in ctx], tok)
    for s in range(4):  # Euler with v' = (w - x) / (1 - tau) ends exactly on w, every scale
        assert torch.allclose(full[s][:, 0], w[s], atol=1e-4), s
    model.cfg.rectification_strength = 0.5
    half = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    assert not torch.equal(half[-1], plain[-1]) and not torch.equal(half[-1], full[-1])


@pytest.mark.parametrize("temperature", [0.0, 1.0])
def test_sampo_off_is_unchanged_and_never_calls_rectification(monkeypatch, temperature):
    model = tiny_sampo(seed=5, sample_temperature=temperature)
    tok = PoolTokenizer()
    ctx = [z[:, :TC] for z in _context(tok)]
    ctx_act, plan = actions(1, TC - 1, seed=2), actions(2, HORIZON, seed=3)
    plain = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    _forbid(monkeypatch)
    model.cfg.rectification_strength = 50.0
    again = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    assert all(torch.equal(a, b) for a, b in zip(plain, again))


def test_sampo_strong_rectification_picks_the_codes_of_the_warped_latent():
    model = tiny_sampo(seed=6, sample_temperature=1.0)
    tok = PoolTokenizer()
    ctx = [z[:, :TC] for z in _context(tok)]
    ctx_act, plan = actions(1, TC - 1, seed=2), actions(1, 1, seed=3)
    plain = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    model.cfg.rectification, model.cfg.rectification_strength = True, 1e6
    strong = model.rollout(ctx, plan, context_actions=ctx_act, seed=11).latents
    w = warped_targets([z[:, 0] for z in ctx], [z[:, 1] for z in ctx], tok)[-1]
    want = model.codebook.latent(model.codebook.quantize(w))  # residual quantisation of w
    assert torch.allclose(strong[-1][:, 0], want, atol=1e-5)
    assert not torch.allclose(plain[-1][:, 0], want, atol=1e-3)
