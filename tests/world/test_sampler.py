"""The fast inference path (sampo.world.sampler) computes what the reference path computes: bit for
bit in bf16 where the CPU's bf16 products do not depend on the buffers (held, prepacked weights,
flow-time tables and the other restructurings change no rounding; see
``tests.world.testkit.BF16_EXACT``), to float32 rounding in float32, to bf16 rounding with
``fused`` and under ``torch.compile``; its weight cache follows in-place updates; unsupported
modes fall back."""

from __future__ import annotations

import warnings

import pytest
import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.packed import PackedLinear
from sampo.world.sampler import sampler_for, supports
from tests.world.testkit import (
    FP32_EXACT,
    NATIVE_BF16,
    actions,
    bf16_agree,
    perturb,
    pyramid,
    tiny_model,
)

TC, HORIZON = 2, 3


def _same(a: torch.Tensor, b: torch.Tensor, exact: bool, ulps: int = 4) -> bool:
    """Bit-identical where ``exact``, else within ``ulps`` units of the dtype's rounding of the
    largest value."""
    if exact:
        return torch.equal(a, b)
    ulp = torch.finfo(a.dtype).eps * float(a.abs().max())
    return float((a.float() - b.float()).abs().max()) <= ulps * ulp


CONFIGS = {
    "acvf": dict(),
    "heun_delta_history": dict(ode_solver="heun", flow_target="delta", renderer_history=2),
    "adaln_no_rope": dict(action_mode="adaln", rope="none"),
    "concat_scale_index": dict(action_mode="concat", rope="scale_index", planner="single"),
    "acvf_head_only": dict(acvf_in_blocks=False, sample_temperature=0.5),
    "action_free": dict(action_conditioned=False),
    "fourier_abs_pos": dict(action_fourier=3, renderer_abs_pos=True),
    "acvf_guided": dict(action_guidance=2.0),
    "adaln_guided_heun": dict(action_mode="adaln", action_guidance=0.5, ode_solver="heun"),
    "fine_context_no_coarse": dict(coarse_fine_context=True, coarse_condition="none"),
}


def _model(**overrides):
    return perturb(tiny_model(seed=2, **overrides), std=0.2, seed=3).eval()


def _rollouts(model, dtype, b=1, n=3, **fast_kw):
    ctx = pyramid(b, TC, model.cfg.latent_channels, seed=5, scales=model.cfg.scales)
    kw = dict(seed=11, dtype=dtype, return_velocities=True)
    if model.cfg.action_conditioned:
        kw.update(actions=actions(n, HORIZON, seed=6), context_actions=actions(b, TC - 1, seed=7))
    else:
        kw.update(actions=None, horizon=HORIZON)
    ref = model.rollout(ctx, fast=False, **kw)
    fast = model.rollout(ctx, fast=True, **fast_kw, **kw)
    return ref, fast


def _parts(out):
    parts = list(out.latents)
    if out.drift is not None:
        parts += list(out.drift) + list(out.control)
    return parts


def _gap(a, b) -> float:
    return max(float((x - y).abs().max()) for x, y in zip(_parts(a), _parts(b)))


def _bf16_agree(ref, fast) -> bool:
    return bf16_agree(_parts(ref), _parts(fast))


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("b,n", [(1, 3), (2, 2)], ids=["shared_context", "batch"])
def test_bf16_fast_path_is_bit_identical_where_bf16_is_exact(name, b, n):
    model = _model(**CONFIGS[name])
    # one scale at a time: scale packing has its own bounds (tests/world/test_scale_packing.py)
    ref, fast = _rollouts(model, "bfloat16", b, n, pack=False)
    assert _bf16_agree(ref, fast)
    assert (ref.drift is None) == (not model.cfg.uses_acvf)
    assert float(ref.latents[-1].std()) > 0.05  # not a vacuous (constant) rollout


@pytest.mark.parametrize("name", list(CONFIGS))
def test_fp32_fast_path_matches_to_float32_rounding(name):
    model = _model(**CONFIGS[name])
    ref, fast = _rollouts(model, "float32")
    # MKL picks other kernels for the few rows of the batched time table: last-bit differences
    assert _gap(ref, fast) < 2e-5


def test_fp32_velocity_network_is_bit_identical_on_one_step():
    """With one time and batch 1 the time table has the reference's row counts: the restructured
    network (held weights, one-call rotary, value-only single-token attention) then computes the
    same products: exact on an Intel AVX-512 / AMX CPU. On an AVX2-only CPU the prepacked weights'
    kernel sums the 64 tokens of the 8x8 scale in another order (measured: 1.2e-6 at a largest
    value of 5.5, 2.5 float32 ulps there), and so does MKL on an AVX-512 AMD EPYC, so there the
    check allows 8 ulps of the largest."""
    model = _model()
    r, sampler = model.renderer, sampler_for(model, torch.float32)
    for s, side in enumerate(model.cfg.scales):
        ctx = torch.randn(1, r.context_channels, side, side)
        x = torch.randn(1, model.cfg.latent_channels, side, side)
        state, act, tau = torch.randn(1, 1, model.cfg.planner_dim), torch.randn(1, 2), 0.3
        with torch.no_grad():
            plan = r.prepare([ctx], state, act, [s])
            want = r.velocity([x], torch.full((1, 1), tau), plan)
            got = sampler.velocity(x, plan, sampler.time_table(plan, torch.tensor([tau]))[0])
        assert _same(want.velocity[0], got[0], FP32_EXACT, ulps=8)
        assert _same(want.control_residual[0], got[2], FP32_EXACT, ulps=8)


@pytest.mark.parametrize("name", ["acvf", "heun_delta_history"])
def test_fused_bf16_path_matches_to_bf16_rounding(name):
    model = _model(**CONFIGS[name])
    ref, fused = _rollouts(model, "bfloat16", fused=True)
    scale = max(float(x.abs().max()) for x in ref.latents)
    assert _gap(ref, fused) < 0.05 * scale  # a few bf16 ulps, carried through 3 frames
    assert not all(torch.equal(x, y) for x, y in zip(ref.latents, fused.latents))


def test_sampler_cache_follows_weight_updates():
    model = _model()
    _rollouts(model, "bfloat16")
    first = sampler_for(model, torch.bfloat16)
    assert sampler_for(model, torch.bfloat16) is first
    with torch.no_grad():  # an optimiser step updates weights in place
        model.renderer.blocks[0].mlp.fc1.weight.mul_(1.5)
    assert sampler_for(model, torch.bfloat16) is not first
    ref, fast = _rollouts(model, "bfloat16")
    assert _bf16_agree(ref, fast)


def test_model_stays_picklable_and_collectable_after_fast_rollouts():
    import gc
    import io
    import weakref

    model = _model()
    _rollouts(model, "bfloat16")
    torch.save(model, io.BytesIO())  # nothing packed is attached to the model
    ref = weakref.ref(model)
    del model
    gc.collect()
    assert ref() is None  # the sampler cache does not keep the model alive


def test_crossattn_baseline_falls_back_to_the_reference_path():
    model = _model(action_mode="crossattn")
    assert not supports(model)
    ref, fast = _rollouts(model, "float32")
    assert all(torch.equal(x, y) for x, y in zip(ref.latents, fast.latents))


def test_failing_compile_warns_and_runs_eagerly(monkeypatch):
    model = _model()

    def broken(*args, **kwargs):
        raise RuntimeError("no compiler here")

    monkeypatch.setattr(torch, "compile", broken)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ref, fast = _rollouts(model, "bfloat16", compile=True)
    assert any("running eagerly" in str(w.message) for w in caught)
    assert _bf16_agree(ref, fast)


@pytest.mark.slow
def test_compiled_path_matches_to_bf16_rounding():
    pytest.importorskip("torch._inductor")
    model = _model(scales=[1, 2], ode_steps=[2, 2], planner_grid=2)
    ref, comp = _rollouts(model, "bfloat16", compile=True)
    scale = max(float(x.abs().max()) for x in ref.latents)
    assert _gap(ref, comp) < 0.05 * scale


@pytest.mark.slow
def test_compiled_graphs_stay_right_when_guards_are_skipped(monkeypatch):
    """Warm shapes run under dynamo's ``skip_guard_eval_unsafe`` stance (only the guards that
    tell cached graphs apart). Two models of one architecture, whose frozen weights differ, each
    agree with their own reference, the second time too."""
    pytest.importorskip("torch._inductor")
    from sampo.world import compiled_net

    entered = []
    real = compiled_net._skip_guards
    monkeypatch.setattr(compiled_net, "_skip_guards", lambda: entered.append(1) or real())
    kw = dict(scales=[1, 2], ode_steps=[2, 2], planner_grid=2)
    first, second = _model(**kw), perturb(_model(**kw), seed=9).eval()
    for model in (first, second, first, second):
        ref, comp = _rollouts(model, "float32", compile=True)
        assert _gap(ref, comp) < 1e-4
    assert entered  # warm shapes did skip the full guards
    assert _gap(_rollouts(first, "float32")[0], _rollouts(second, "float32")[0]) > 1e-2


@pytest.mark.parametrize("dtype", [torch.float32, torch.bfloat16])
@pytest.mark.parametrize("bias", [True, False])
def test_packed_linear_gives_the_bits_of_f_linear(dtype, bias):
    torch.manual_seed(0)
    lin = nn.Linear(24, 36, bias=bias)
    packed = PackedLinear(lin, dtype)
    value = PackedLinear(lin, dtype, rows=slice(24, 36))
    w = lin.weight.detach().to(dtype)
    b = None if lin.bias is None else lin.bias.detach().to(dtype)
    for shape in [(1, 24), (3, 24), (2, 5, 24), (40, 24)]:
        x = torch.randn(shape).to(dtype)
        assert torch.equal(packed(x), F.linear(x, w, b))
        assert torch.equal(value(x), F.linear(x, w[24:], None if b is None else b[24:]))
    # non-contiguous: made row-major (emulated bf16 may round a copied buffer otherwise)
    exact = dtype == torch.float32 or NATIVE_BF16
    xt = torch.randn(7, 2, 24).to(dtype).transpose(0, 1)
    assert _same(packed(xt), F.linear(xt.contiguous(), w, b), exact, ulps=1)
    x1 = torch.randn(1, 24, 1).to(dtype).transpose(1, 2)  # one token of a (B, C, 1, 1) map
    assert _same(packed(x1), F.linear(x1.contiguous(), w, b), exact, ulps=1)


def test_a_bf16_residual_stream_stays_within_the_fused_bound():
    """The renderer's residual stream is float32 on every path (as the reference); held in bf16
    (``VelocityNet.stream``, what benchmarks/fused_stream.py measures) the fused rollout moves,
    but within the fused bound."""
    model = _model()
    ref, fused = _rollouts(model, "bfloat16", fused=True)
    net = sampler_for(model, torch.bfloat16, fused=True).net
    assert net.stream == torch.float32
    assert sampler_for(model, torch.bfloat16).net.stream == torch.float32
    net.stream = torch.bfloat16
    _, bf16_stream = _rollouts(model, "bfloat16", fused=True)
    net.stream = torch.float32
    scale = max(float(x.abs().max()) for x in ref.latents)
    assert _gap(ref, bf16_stream) < 0.05 * scale
    assert not all(torch.equal(x, y) for x, y in zip(fused.latents, bf16_stream.latents))


def test_a_failing_cpp_wrapper_falls_back_to_the_python_wrapper(monkeypatch):
    """Small CPU batches compile with inductor's C++ wrapper; where that fails, the Python wrapper
    is used from then on (compilation stays on), not eager mode."""
    from sampo.world import compiled_net

    model = _model()
    calls = []

    def fake(self, args, cpp):
        calls.append(cpp)
        if cpp:
            raise RuntimeError("no C++ toolchain")
        return self.net(*args)

    monkeypatch.setattr(compiled_net.CompiledNet, "_call", fake)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        ref, fast = _rollouts(model, "bfloat16", compile=True)
    assert calls[:2] == [True, False] and not any(calls[1:])
    assert any("C++ wrapper failed" in str(w.message) for w in caught)
    assert not any("running eagerly" in str(w.message) for w in caught)
    assert sampler_for(model, torch.bfloat16, compile=True).compile
    assert _bf16_agree(ref, fast)
