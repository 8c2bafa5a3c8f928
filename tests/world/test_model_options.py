"""Options beyond the paper's defaults: the flow target (``latent`` | ``delta``), the sampling
temperature, the scaled ACVF gate and the coarse-condition noise; each keeps the properties the
method relies on."""

import pytest
import torch

from tests.world.testkit import actions, perturb, pyramid, tiny_model, train_steps


def _rollout(model, seed, lat, act):
    ctx = [z[:, :2] for z in lat]
    out = model.rollout(ctx, act[:, 1:4], context_actions=act[:, :1], seed=seed, decode=False)
    return out.latents


def test_delta_target_is_the_change_from_the_last_history_frame_and_inverts():
    model = tiny_model(flow_target="delta")
    lat = pyramid(2, 3, seed=1)
    hist = torch.stack([lat[-1][:, 0], lat[-1][:, 1]], dim=1)  # (B, K=2, C, H, W)
    nxt = lat[-1][:, 2]
    target = model.flow_target(nxt, hist)
    assert torch.allclose(target, nxt - lat[-1][:, 1])
    assert torch.allclose(model.from_flow(target, hist), nxt)
    # a static scene is the zero target
    assert model.flow_target(hist[:, -1], hist).abs().max() == 0
    plain = tiny_model(flow_target="latent")
    assert torch.equal(plain.flow_target(nxt, hist), nxt) and torch.equal(
        plain.from_flow(nxt, hist), nxt
    )


@pytest.mark.parametrize("target", ["latent", "delta"])
def test_both_targets_train_and_their_cached_rollout_equals_recomputation(target):
    model = train_steps(tiny_model(flow_target=target), 2)
    model = perturb(model).eval()
    lat, act = pyramid(1, 2, seed=3), actions(1, 4, seed=4)
    ctx = [z[:, :2] for z in lat]
    kw = dict(context_actions=act[:, :1], seed=5, decode=False)
    inc = model.rollout(ctx, act[:, 1:], incremental=True, **kw).latents
    full = model.rollout(ctx, act[:, 1:], incremental=False, **kw).latents
    for a, b in zip(inc, full):
        assert torch.allclose(a, b, atol=1e-5, rtol=0)


def test_zero_temperature_is_deterministic_and_one_is_the_flow_noise():
    lat, act = pyramid(1, 2, seed=6), actions(1, 4, seed=7)
    cold = perturb(tiny_model(sample_temperature=0.0)).eval()
    a, b = _rollout(cold, 0, lat, act), _rollout(cold, 1, lat, act)
    assert all(torch.equal(x, y) for x, y in zip(a, b))  # the seed does not matter at T = 0
    warm = perturb(tiny_model(sample_temperature=1.0)).eval()
    a, b = _rollout(warm, 0, lat, act), _rollout(warm, 1, lat, act)
    assert any((x - y).abs().max() > 1e-4 for x, y in zip(a, b))


def test_scaled_gate_keeps_the_residual_zero_at_init_and_for_the_noop():
    model = tiny_model(acvf_eta_scale=10.0)
    for m in model.modules():
        if hasattr(m, "eta_scale"):
            assert m.eta_scale == 10.0 and torch.equal(m.eta, torch.zeros_like(m.eta))
    model = train_steps(model, 3)
    lat = pyramid(2, 2, seed=8)
    s = 2
    x = torch.randn(2, 4, 4, 4)
    hist = model.history_frames([lat[s][:, 0], lat[s][:, 1]])
    states = [h[:, -1] for h in model.predict_states([z[:, :2] for z in lat], actions(2, 1))]
    coarse = [z[:, 1] for z in lat[:s]]
    out = model.velocity(x, 0.5, s, coarse, hist, states[s], torch.zeros(2, 2))
    assert out.control_residual[0].abs().max() == 0
    moved = model.velocity(x, 0.5, s, coarse, hist, states[s], torch.ones(2, 2))
    assert moved.control_residual[0].abs().max() > 0


@torch.no_grad()
def test_coarse_noise_perturbs_only_the_condition_of_the_finer_scales():
    """Conditioning augmentation noises z_{t+1}^{<s} where it conditions scale s: the coarsest
    scale, which has no coarser condition, keeps its exact flow error; every finer one moves."""
    lat, act = pyramid(2, 4), actions(2, 3)
    terms = {}
    for noise in (0.0, 0.5):
        model = perturb(tiny_model(coarse_noise=noise), std=0.05)
        _, terms[noise] = model.loss(lat, act, generator=torch.Generator().manual_seed(3))
    assert torch.equal(terms[0.0]["flow_s0"], terms[0.5]["flow_s0"])
    for s in (1, 2, 3):
        assert not torch.equal(terms[0.0][f"flow_s{s}"], terms[0.5][f"flow_s{s}"])


def test_ode_steps_is_an_inference_override_of_a_trained_model():
    """``sampo eval ... model.ode_steps=[1,1,1,1]``: fewer Euler steps per scale of Algorithm 2,
    the weights untouched; the rollout is the one sampled with those steps given explicitly."""
    from sampo.core.config import ConfigError
    from sampo.world.persist import apply_inference_overrides

    model = perturb(tiny_model(ode_steps=[3, 3, 2, 2])).eval()
    lat, act = pyramid(1, 2, seed=9), actions(1, 4, seed=10)
    own = _rollout(model, 0, lat, act)
    ctx = [z[:, :2] for z in lat]
    kw = dict(context_actions=act[:, :1], seed=0, decode=False)
    given = model.rollout(ctx, act[:, 1:4], steps=[1, 1, 1, 1], **kw).latents
    assert apply_inference_overrides(model, ["model.ode_steps=[1,1,1,1]"])
    assert model.cfg.ode_steps == [1, 1, 1, 1]
    fewer = _rollout(model, 0, lat, act)
    assert all(torch.equal(x, y) for x, y in zip(fewer, given))
    assert any((x - y).abs().max() > 1e-4 for x, y in zip(fewer, own))
    for bad in ("model.ode_steps=[1,1]", "model.ode_steps=[0,1,1,1]"):
        with pytest.raises(ConfigError, match="ode_steps"):
            apply_inference_overrides(model, [bad])
    assert model.cfg.ode_steps == [1, 1, 1, 1]  # a refused override changes nothing
