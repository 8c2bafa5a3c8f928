"""The conference model SAMPO as a baseline (``model.family=sampo``): next-scale token order,
motion prompts from optical flow, its rollout (same interface as SAMPO++'s), persistence, and a
short training run through ``sampo train``'s entry point that overfits a few clips."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from sampo.core.config import ConfigError, load_config
from sampo.world import WorldModel
from sampo.world.rectification import attach_tokenizer
from sampo.world.sampo import SampoConfig, SampoModel, SampoTrainConfig
from sampo.world.sampo.motion import FEATURES, motion_prompts
from sampo.world.sampo.tokens import flatten_tokens, split_tokens, token_scales
from sampo.world.train import load_world_config, train_world_model
from tests.helpers.tiny_world import TINY_TOKENIZER, square_episode, write_store
from tests.world.testkit import PoolTokenizer, actions, perturb, pyramid

SCALES = [1, 2, 4, 8]
L = sum(s * s for s in SCALES)


def tiny_sampo(seed: int = 0, **kw) -> SampoModel:
    base = dict(
        latent_channels=4, codebook_size=16, planner_dim=32, planner_depth=1, planner_heads=2,
        renderer_dim=32, renderer_depth=2, renderer_heads=2, motion_points=4, motion_grid=4,
        max_history=3, inference_dtype="float32",
    )  # fmt: skip
    torch.manual_seed(seed)
    model = SampoModel(SampoConfig(**{**base, **kw}))
    perturb(model, std=0.2, seed=seed)  # open the zero-initialised adaLN gates
    g = torch.Generator().manual_seed(seed)
    model.codebook.codes.copy_(torch.randn(model.codebook.codes.shape, generator=g))
    attach_tokenizer(model, PoolTokenizer())  # decodes context latents for the motion prompts
    return model.eval()


def _teacher_forced_logits(model, tokens, cond, hist, prompts):
    maps = split_tokens(tokens, model.cfg.scales)
    return model.transformer(hist, prompts, cond, model.codebook.scale_inputs(maps))


def test_tokens_run_coarse_to_fine_and_each_scale_sees_only_coarser_ones():
    assert token_scales(SCALES).tolist() == [0] + [1] * 4 + [2] * 16 + [3] * 64
    maps = [torch.randint(0, 16, (2, s, s)) for s in SCALES]
    flat = flatten_tokens(maps)
    assert flat.shape == (2, L) and torch.equal(flat[:, 1:5], maps[1].flatten(1))
    assert all(torch.equal(a, b) for a, b in zip(split_tokens(flat, SCALES), maps))

    model = tiny_sampo()
    g = torch.Generator().manual_seed(1)
    m = 3
    hist = [torch.randn(m, 1, 4, s, s, generator=g) for s in SCALES]
    prompts = model.prompt_tokens(torch.randn(m, 4, FEATURES, generator=g))
    cond = model.condition(torch.randn(m, 32, generator=g), torch.randn(m, 2, generator=g))
    tokens = torch.randint(0, 16, (m, L), generator=g)
    with torch.no_grad():
        base = _teacher_forced_logits(model, tokens, cond, hist, prompts)
        bounds = np.cumsum([0] + [s * s for s in SCALES])
        for j in range(len(SCALES) - 1):  # change the codes of scale j only
            other = tokens.clone()
            other[:, bounds[j] : bounds[j + 1]] = (other[:, bounds[j] : bounds[j + 1]] + 1) % 16
            new = _teacher_forced_logits(model, other, cond, hist, prompts)
            assert torch.equal(new[:, : bounds[j + 1]], base[:, : bounds[j + 1]]), j  # <= j
            assert (new[:, bounds[j + 1] :] - base[:, bounds[j + 1] :]).abs().max() > 1e-4, j


def test_greedy_sampling_is_the_argmax_of_the_teacher_forced_logits():
    model = tiny_sampo(seed=2)
    g = torch.Generator().manual_seed(3)
    m = 4
    hist = [torch.randn(m, 1, 4, s, s, generator=g) for s in SCALES]
    prompts = model.prompt_tokens(torch.randn(m, 4, FEATURES, generator=g))
    state, act = torch.randn(m, 32, generator=g), torch.randn(m, 2, generator=g)
    with torch.no_grad():
        nxt = model.sample_next(state, hist, act, prompts)  # temperature given, no noise: argmax
        drawn = flatten_tokens(nxt.tokens)
        logits = _teacher_forced_logits(model, drawn, model.condition(state, act), hist, prompts)
    assert torch.equal(logits.argmax(-1), drawn)
    assert len(torch.unique(drawn)) > 1
    # the frame it returns is the embedded tokens, normalised like the tokenizer's latents
    assert torch.allclose(nxt.latents[-1], model.codebook.latent(nxt.tokens))


def _translated(dx: float, dy: float, frames: int = 3, size: int = 64) -> np.ndarray:
    """A smooth random texture moved by (dx, dy) pixels per frame: ``(frames, H, W)`` uint8."""
    rng = np.random.default_rng(0)
    pad = size // 2
    big = cv2.GaussianBlur((rng.random((size + 2 * pad,) * 2) * 255).astype(np.float32), (0, 0), 2)
    big = (big - big.min()) / (big.max() - big.min()) * 255
    out = []
    for t in range(frames):
        shift = np.float32([[1, 0, dx * t], [0, 1, dy * t]])
        out.append(cv2.warpAffine(big, shift, big.shape[::-1])[pad:-pad, pad:-pad])
    return np.stack(out).astype(np.uint8)


@pytest.mark.parametrize("method", ["dis", "farneback"])
def test_motion_prompts_recover_a_known_translation(method):
    dx, dy = 2.0, -1.0
    gray = np.stack([_translated(dx, dy), _translated(0, 0)])  # (2, T=3, 64, 64)
    p = motion_prompts(gray, points=8, grid=8, method=method).numpy()
    assert p.shape == (2, 8, FEATURES)
    unit = 16.0 / 64  # velocities in sixteenths of the frame per step
    want = np.array([dx * unit, dy * unit])
    for feat in (p[0, :, 2:4], p[0, :, 4:6]):  # mean and last velocity of every trajectory
        assert np.abs(feat - want).max() < 0.1, feat  # within 0.4 px of the 2.2 px per step
        assert np.abs(np.median(feat, 0) - want).max() < 0.03, feat
    # the end points moved by two steps from the lattice they started on (fractions of 64 px)
    start = (np.arange(8) + 0.5) / 8
    assert np.all(p[0, :, 0] > 0.03) and np.all(p[0, :, 6] == 1)
    assert np.abs(p[1, :, 2:6]).max() < 0.02  # a static texture: no motion
    assert not np.isin(np.round(p[0, :, 0], 4), np.round(start, 4)).all()
    single = motion_prompts(gray[:, :1], points=8, grid=8, method=method).numpy()
    assert np.all(single[..., 2:] == 0)  # one context frame: no velocity, the flag is 0


def test_rollout_is_incremental_seedable_and_shares_a_context():
    model = tiny_sampo(seed=4, sample_temperature=1.0)
    ctx, ctx_act = pyramid(1, 3, seed=7), actions(1, 2, seed=8)
    plans = actions(3, 4, seed=9)
    plans[2] = plans[1]

    def run(**kw):
        return model.rollout(ctx, plans, context_actions=ctx_act, **kw).latents

    a = run(seed=0, shared_noise=True)
    assert all(torch.equal(x, y) for x, y in zip(a, run(seed=0, shared_noise=True)))
    assert all(torch.equal(x, y) for x, y in zip(a, run(seed=0, shared_noise=True,
                                                        incremental=False)))  # fmt: skip
    assert torch.equal(a[-1][1], a[-1][2])  # same plan, same noise
    assert not torch.equal(a[-1][0], a[-1][1])  # the actions matter
    assert not all(torch.equal(x, y) for x, y in zip(a, run(seed=1, shared_noise=True)))
    for i in range(3):  # a candidate alone draws the same noise as in the shared batch
        solo = model.rollout(ctx, plans[i : i + 1], context_actions=ctx_act, seed=0)
        assert all(torch.equal(x[i : i + 1], y) for x, y in zip(a, solo.latents)), i
    assert a[0].shape == (3, 4, 4, 1, 1) and a[-1].shape == (3, 4, 4, 8, 8)
    # SAMPO++'s inference-path options (sampo.world.sampler) are accepted and change nothing
    opts = run(seed=0, shared_noise=True, fast=False, compile=True, fused=True)
    assert all(torch.equal(x, y) for x, y in zip(a, opts))


def test_rollout_takes_the_arguments_of_sampo_pp():
    import inspect

    from sampo.world.rollout import rollout as sampo_pp_rollout
    from sampo.world.sampo.rollout import rollout as sampo_rollout

    names = list(inspect.signature(sampo_pp_rollout).parameters)
    assert names == list(inspect.signature(sampo_rollout).parameters)


def _vq_tokenizer(frames: np.ndarray, codes: int = 16):
    """A tiny VQ tokenizer whose codebook is initialised on ``frames`` (uint8 (N, 64, 64, 3))."""
    from sampo.tokenizer.vq import VQTokenizer
    from sampo.tokenizer.vq_config import VQTokenizerConfig

    torch.manual_seed(0)
    over = [*TINY_TOKENIZER, f"codebook_size={codes}"]
    tok = VQTokenizer(load_config(VQTokenizerConfig, overrides=over))
    x = torch.from_numpy(frames).permute(0, 3, 1, 2).float() / 255
    tok.train()
    with torch.no_grad():
        tok(x)  # the first training call takes the codes from the data
        tok.eval()
        tok.set_latent_stats(tok.moments(x)[0])
    return tok


@pytest.fixture(scope="module")
def clips(tmp_path_factory):
    root = tmp_path_factory.mktemp("sampo")
    rng = np.random.default_rng(0)
    eps = [square_episode(6, rng) for _ in range(3)]  # 2 x 3 training windows of 2 + 2 frames
    write_store(root / "data", eps, {"train": [0, 1], "test": [2]})
    _vq_tokenizer(np.concatenate([f for f, _ in eps])).save_pretrained(root / "tok")
    return root


TINY_RUN = [
    "model.family=sampo", "model.planner_dim=32", "model.planner_depth=1",
    "model.planner_heads=2", "model.renderer_dim=32", "model.renderer_depth=1",
    "model.renderer_heads=2", "model.motion_points=4", "model.motion_grid=4",
    "model.inference_dtype=float32", "model.sample_temperature=0",
    "train.batch_size=6", "train.lr=5e-3", "train.warmup_steps=5", "train.weight_decay=0",
    "train.log_every=5", "train.eval_every=0", "train.sample_every=0", "train.ckpt_every=0",
    "train.tensorboard=false", "train.progress=false", "train.precision=fp32",
    "data.context=2", "data.horizon=2", "data.eval_clips=0",
]  # fmt: skip


def test_family_selects_the_sampo_config_and_refuses_what_it_lacks():
    cfg = load_world_config(None, ["model.family=sampo", "model.renderer_dim=64"])
    assert isinstance(cfg, SampoTrainConfig) and cfg.model.renderer_dim == 64
    preset = load_world_config("pusht-quick", ["model.family=sampo"])  # SAMPO++ keys left out
    assert preset.model.planner_dim == 128 and preset.train.steps == 3000
    with pytest.raises(ConfigError, match="self-forcing"):
        load_world_config(None, ["model.family=sampo", "rollout.enabled=true"])
    with pytest.raises(ConfigError, match="action_mode"):
        load_world_config(None, ["model.family=sampo", "model.action_mode=acvf"])
    with pytest.raises(ConfigError, match="family"):
        load_world_config(None, ["model.family=var"])
    assert not isinstance(load_world_config(None, ["model.family=sampo++"]), SampoTrainConfig)


@pytest.mark.slow
def test_a_short_sampo_run_overfits_a_few_clips(clips):
    """200 steps (about 10 s on a free CPU core) on six windows of the square world: the
    teacher-forced token accuracy nears 1, and the two-step greedy rollouts from the real
    contexts reproduce the next frames far better than copying the last one."""
    torch.set_num_threads(1)
    run = clips / "run"
    cfg = load_world_config(None, [*TINY_RUN, "train.steps=200", "model.renderer_depth=2"])
    result = train_world_model(clips / "data", run, clips / "tok", cfg)
    assert result.status == "completed"
    rows = [json.loads(x) for x in (run / "log.jsonl").read_text().splitlines()]
    train = [r for r in rows if r.get("kind") == "train"]
    first, last = train[0], train[-1]
    assert last["ce"] < 0.05 * first["ce"], (first["ce"], last["ce"])  # observed ~0.002
    assert last["acc"] > 0.95, last

    model = WorldModel.from_pretrained(run / "model")  # either family loads from a directory
    assert isinstance(model, SampoModel) and model.cfg.codebook_size == 16
    from sampo.data.store import EpisodeStore
    from sampo.data.windows import WindowDataset
    from sampo.world.persist import load_tokenizer

    tok = load_tokenizer(run / "model")
    win = WindowDataset(EpisodeStore.open(clips / "data"), "train", 2, 2)
    frames = torch.stack([win[i]["frames"] for i in range(len(win))])  # (6, 4, H, W, 3)
    acts = torch.stack([win[i]["actions"] for i in range(len(win))])
    truth = tok.encode(frames[:, 2:])  # the quantised latents of the two next frames
    out = model.rollout(frames[:, :2], acts[:, 1:], context_actions=acts[:, :1], tokenizer=tok)
    err = (out.latents[-1] - truth).pow(2).mean().sqrt()
    copy = (tok.encode(frames[:, 1:2]) - truth).pow(2).mean().sqrt()
    assert err < 0.4 * copy, (float(err), float(copy))  # observed 0.12 vs 0.64
