"""The rollout of Algorithm 2: the cached incremental planner equals full recomputation, noise is
seedable, candidates sharing one context (MPC) match their solo rollouts under shared noise, and
generated frame k depends on actions a_{<=k} only."""

from __future__ import annotations

import pytest
import torch

from tests.world.testkit import PoolTokenizer, actions, perturb, pyramid, tiny_model

TC, HORIZON = 3, 5


def _model(**overrides):
    # max_history 3 < TC + HORIZON: the sliding window is exercised
    return perturb(tiny_model(seed=4, max_history=3, **overrides), seed=5).eval()


def _context(b: int = 1, seed: int = 7):
    return pyramid(b, TC, seed=seed), actions(b, TC - 1, seed=seed + 1)


def _max_gap(a, b) -> float:
    return max(float((x - y).abs().max()) for x, y in zip(a, b))


@pytest.mark.parametrize(
    "overrides",
    [dict(), dict(planner="single"), dict(action_conditioned=False), dict(rope="scale_index")],
    ids=["multi", "single", "action_free", "scale_index"],
)
def test_incremental_rollout_equals_full_recomputation(overrides):
    model = _model(**overrides)
    ctx, ctx_act = _context(b=2)
    if model.cfg.action_conditioned:
        kw = dict(actions=actions(2, HORIZON, seed=9), context_actions=ctx_act)
    else:
        kw = dict(actions=None, horizon=HORIZON)
    inc = model.rollout(ctx, seed=3, incremental=True, return_velocities=True, **kw)
    full = model.rollout(ctx, seed=3, incremental=False, return_velocities=True, **kw)
    assert _max_gap(inc.latents, full.latents) < 1e-5
    if model.cfg.uses_acvf:
        assert _max_gap(inc.drift, full.drift) < 1e-5
        assert _max_gap(inc.control, full.control) < 1e-5
    # the history matters, so the comparison is not vacuous: another context, other futures
    other = model.rollout(_context(b=2, seed=20)[0], seed=3, **{**kw, "context_actions": ctx_act})
    late = [z[:, -1] for z in inc.latents], [z[:, -1] for z in other.latents]
    assert _max_gap(*late) > 1e-3


def test_rollouts_are_seedable():
    model = _model()
    ctx, ctx_act = _context()
    plan = actions(4, HORIZON, seed=9)

    def run(**kw):
        return model.rollout(ctx, plan, context_actions=ctx_act, **kw).latents

    a, b = run(seed=0), run(seed=0)
    assert all(torch.equal(x, y) for x, y in zip(a, b))
    c = run(generator=torch.Generator().manual_seed(0))
    assert all(torch.equal(x, y) for x, y in zip(a, c))
    assert _max_gap(a, run(seed=1)) > 1e-2


def test_candidates_sharing_a_context_match_their_solo_rollouts_under_shared_noise():
    model = _model()
    ctx, ctx_act = _context()
    plans = actions(4, HORIZON, seed=9)
    plans[2] = plans[1]  # two identical candidates
    batch = model.rollout(ctx, plans, context_actions=ctx_act, seed=5, shared_noise=True)
    for i in range(4):
        for shared in (True, False):  # with one candidate both draw the same noise
            solo = model.rollout(
                ctx, plans[i : i + 1], context_actions=ctx_act, seed=5, shared_noise=shared
            )
            assert _max_gap([z[i : i + 1] for z in batch.latents], solo.latents) < 1e-5, i
    assert _max_gap([z[1] for z in batch.latents], [z[2] for z in batch.latents]) < 1e-6
    assert _max_gap([z[0] for z in batch.latents], [z[1] for z in batch.latents]) > 1e-3
    # sharing the context by expansion equals repeating it for every candidate
    rep_ctx, rep_act = [z.expand(4, *z.shape[1:]) for z in ctx], ctx_act.expand(4, -1, -1)
    rep = model.rollout(rep_ctx, plans, context_actions=rep_act, seed=5, shared_noise=True)
    assert _max_gap(rep.latents, batch.latents) < 1e-5
    # without shared noise, identical candidates get independent samples
    indep = model.rollout(ctx, plans, context_actions=ctx_act, seed=5)
    assert _max_gap([z[1] for z in indep.latents], [z[2] for z in indep.latents]) > 1e-3


def test_generated_frame_k_depends_on_actions_up_to_k_only():
    model = _model()
    ctx, ctx_act = _context()
    plan = actions(1, HORIZON, seed=9)
    base = model.rollout(ctx, plan, context_actions=ctx_act, seed=2).latents
    for k in (0, 2):
        changed = plan.clone()
        changed[:, k] = -changed[:, k] + 0.5
        out = model.rollout(ctx, changed, context_actions=ctx_act, seed=2).latents
        assert all(torch.equal(z[:, :k], y[:, :k]) for z, y in zip(out, base))
        assert (out[-1][:, k] - base[-1][:, k]).abs().max() > 1e-3


def test_frames_through_the_tokenizer_equal_the_encoded_pyramid():
    from sampo.tokenizer.pyramid import build_pyramid

    model = _model()
    tok = PoolTokenizer()
    frames = torch.randint(0, 256, (1, TC, 64, 64, 3), dtype=torch.uint8)
    ctx = build_pyramid(tok.encode(frames[0]).unsqueeze(0), model.cfg.scales)
    plan, ctx_act = actions(2, HORIZON, seed=9), actions(1, TC - 1)
    a = model.rollout(frames, plan, context_actions=ctx_act, tokenizer=tok, seed=1)
    b = model.rollout(ctx, plan, context_actions=ctx_act, tokenizer=tok, seed=1)
    assert all(torch.equal(x, y) for x, y in zip(a.latents, b.latents))
    assert torch.equal(a.frames, b.frames)
    assert torch.equal(a.frames, tok.decode(a.latents[-1].flatten(0, 1)).view_as(a.frames))


def test_bfloat16_autocast_rollout_stays_close_to_float32():
    model = _model()
    ctx, ctx_act = _context()
    plan = actions(2, 2, seed=9)
    f32 = model.rollout(ctx, plan, context_actions=ctx_act, seed=1, dtype="float32").latents
    bf16 = model.rollout(ctx, plan, context_actions=ctx_act, seed=1, dtype="bfloat16").latents
    assert all(z.dtype == torch.float32 and torch.isfinite(z).all() for z in bf16)
    fine32, fine16 = f32[-1][:, 0], bf16[-1][:, 0]
    assert (fine16 - fine32).norm() / fine32.norm() < 0.05  # first step, finest scale
    assert not torch.equal(fine16, fine32)  # bf16 really ran


def test_rollout_input_errors_name_the_argument():
    model = _model()
    ctx, ctx_act = _context()
    with pytest.raises(ValueError, match="context_actions"):
        model.rollout(ctx, actions(2, 2))  # TC > 1 needs the actions between context frames
    with pytest.raises(ValueError, match="context batch"):
        model.rollout(_context(b=2)[0], actions(3, 2), context_actions=ctx_act.expand(2, -1, -1))
    with pytest.raises(ValueError, match="actions"):
        model.rollout(ctx, None, context_actions=ctx_act)
    with pytest.raises(ValueError, match="horizon"):
        _model(action_conditioned=False).rollout(ctx)


def test_inference_dtype_auto_follows_the_bf16_units_that_training_reads():
    """``inference_dtype=auto`` and training's ``precision=auto`` read one rule: bf16 where the
    CPU has bf16 matrix units (AMX or AVX512-BF16), float32 where bf16 is only emulated."""
    from sampo.core.precision import _cpu_has_bf16_units, resolve_precision
    from sampo.world.rollout import resolve_dtype

    cpu = torch.device("cpu")
    want = torch.bfloat16 if _cpu_has_bf16_units() else torch.float32
    assert resolve_dtype("auto", cpu) == want
    assert (want == torch.bfloat16) == (resolve_precision("auto", cpu) == "bf16")
    assert resolve_dtype("float32", cpu) == torch.float32
    with pytest.raises(ValueError, match="dtype"):
        resolve_dtype("fp16", cpu)
