"""Scale packing (sampo.world.scale_packing): where no scale reads another
(``coarse_condition = "none"``), the scales of a frame integrated in shared loops compute what
the fast path computes one scale at a time (to float32 rounding in float32, bf16 rounding in
bf16), with fewer renderer calls; it stays off where a scale reads the coarser ones."""

from __future__ import annotations

import warnings

import pytest
import torch

from sampo.world.sampler import FastSampler, sampler_for
from sampo.world.scale_packing import packable, step_groups
from tests.world.test_sampler import _parts
from tests.world.testkit import AMX, actions, perturb, pyramid, tiny_model

TC, HORIZON = 2, 3

CONFIGS = {
    "acvf": dict(coarse_condition="none"),
    "fine_context": dict(coarse_condition="none", coarse_fine_context=True),
    "heun_delta_history": dict(
        coarse_condition="none", ode_solver="heun", flow_target="delta", renderer_history=2
    ),
    "adaln_no_rope": dict(coarse_condition="none", action_mode="adaln", rope="none"),
    "unequal_steps": dict(coarse_condition="none", ode_steps=[3, 3, 2, 1]),
}


def _model(**overrides):
    return perturb(tiny_model(seed=2, **overrides), std=0.2, seed=3).eval()


def _rollout(model, dtype, pack=True, b=1, n=3, **kw):
    ctx = pyramid(b, TC, model.cfg.latent_channels, seed=5, scales=model.cfg.scales)
    return model.rollout(
        ctx, actions(n, HORIZON, seed=6), context_actions=actions(b, TC - 1, seed=7), seed=11,
        dtype=dtype, return_velocities=True, pack=pack, **kw,
    )  # fmt: skip


def _gap(a, b) -> tuple[float, float]:
    """Largest absolute difference over latents, drift and control, and the largest value."""
    pa, pb = _parts(a), _parts(b)
    gap = max(float((x - y).abs().max()) for x, y in zip(pa, pb))
    return gap, max(float(x.abs().max()) for x in pa)


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("b,n", [(1, 3), (2, 2)], ids=["shared_context", "batch"])
def test_packed_matches_one_scale_at_a_time_in_float32(name, b, n):
    model = _model(**CONFIGS[name])
    assert packable(model)
    one, packed = _rollout(model, "float32", False, b, n), _rollout(model, "float32", True, b, n)
    gap, top = _gap(one, packed)
    assert gap < 2e-5, gap  # MKL's kernels for other row counts: last-bit differences
    assert (one.drift is None) == (not model.cfg.uses_acvf)
    assert float(one.latents[-1].std()) > 0.05  # not a vacuous (constant) rollout


@pytest.mark.parametrize("name", ["acvf", "fine_context"])
def test_packed_matches_one_scale_at_a_time_in_bf16(name):
    model = _model(**CONFIGS[name])
    one, packed = _rollout(model, "bfloat16", False), _rollout(model, "bfloat16", True)
    gap, top = _gap(one, packed)
    if AMX:  # the matmuls give the same bits for any number of rows
        assert gap == 0.0
    else:  # emulated bf16 rounds by the buffers' layout: bf16 rounding through 3 frames
        assert gap <= 0.05 * top, (gap, top)


def test_packing_cuts_the_renderer_calls(monkeypatch):
    """ode_steps [3, 3, 2, 1]: 3 + 2 + 1 = 6 calls per frame packed (one loop per step count)
    instead of 3 + 3 + 2 + 1 = 9."""
    model = _model(**CONFIGS["unequal_steps"])
    assert step_groups(model.cfg.ode_steps) == [[0, 1], [2], [3]]
    calls = {"n": 0}
    orig = FastSampler.velocity

    def counting(self, *a, **k):
        calls["n"] += 1
        return orig(self, *a, **k)

    monkeypatch.setattr(FastSampler, "velocity", counting)
    for pack, per_frame in [(False, 9), (True, 6)]:
        calls["n"] = 0
        _rollout(model, "float32", pack)
        assert calls["n"] == HORIZON * per_frame


def test_packing_is_off_where_a_scale_reads_another():
    assert not packable(_model())  # the paper's cascade: coarse_condition = "next"
    assert not packable(_model(coarse_condition="none", action_guidance=2.0))
    model = _model()
    # the fast path of such a model is the unpacked one, whatever pack says
    a, b = _rollout(model, "float32", False), _rollout(model, "float32", True)
    assert all(torch.equal(x, y) for x, y in zip(_parts(a), _parts(b)))


def test_packed_sampler_is_cached_apart():
    model = _model(**CONFIGS["acvf"])
    s1 = sampler_for(model, torch.float32, pack=True)
    s2 = sampler_for(model, torch.float32, pack=False)
    assert s1 is not s2 and s1.pack and not s2.pack
    assert sampler_for(model, torch.float32) is s1


def test_packed_fused_path_matches_to_bf16_rounding():
    model = _model(**CONFIGS["acvf"])
    one, fused = _rollout(model, "bfloat16", False), _rollout(model, "bfloat16", fused=True)
    gap, top = _gap(one, fused)
    assert gap < 0.05 * top, (gap, top)


@pytest.mark.slow
def test_packed_compiled_path_matches_to_float32_rounding():
    pytest.importorskip("torch._inductor")
    model = _model(scales=[1, 2], ode_steps=[2, 2], planner_grid=2, coarse_condition="none")
    one = _rollout(model, "float32", False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", UserWarning)  # a failed compile warns and runs eagerly
        comp = _rollout(model, "float32", compile=True)
    gap, _ = _gap(one, comp)
    assert gap < 1e-4, gap
