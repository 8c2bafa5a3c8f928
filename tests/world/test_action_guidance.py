"""Action guidance (ours, ``model.action_guidance``, off at 1): each velocity of the flow ODE
(eq. 11) becomes ``v(a_null) + w (v(a) - v(a_null))`` at the same x_tau, tau, context and planner
state. Properties: w = 0 samples what the no-op action samples, w = 1 changes nothing, one Euler
step on the coarsest scale is affine in w (the control effect is scaled exactly w times), training
mode samples unguided, and a trained model takes it as an inference override."""

from __future__ import annotations

import pytest
import torch

from tests.world.testkit import actions, perturb, pyramid, tiny_model

TC = 2


def _model(**overrides):
    return perturb(tiny_model(seed=2, **overrides), std=0.2, seed=3).eval()


def _next(model, action, steps=None):
    """One generated frame ``z_{t+1}^{1:S}`` after a 2-frame context, x_0 = 0 (T = 0)."""
    lat = pyramid(1, TC, model.cfg.latent_channels, seed=5)
    prev = actions(1, TC - 1, seed=7)
    with torch.no_grad():
        states = [h[:, -1] for h in model.predict_states(lat, prev)]
        history = [model.history_frames([z[:, k] for k in range(TC)]) for z in lat]
        noise = [torch.zeros_like(h[:, -1]) for h in history]
        return model.sample_next(states, history, action, noise=noise, steps=steps).latents


def _set(model, w):
    model.cfg.action_guidance = w
    return model


def test_guidance_zero_samples_the_noop_and_one_changes_nothing():
    model = _model()
    a, null = actions(1, 1, seed=8)[:, 0], torch.zeros(1, 2)
    plain = _next(_set(model, 1.0), a)
    noop = _next(model, null)
    removed = _next(_set(model, 0.0), a)
    assert all(torch.allclose(x, y, atol=1e-6) for x, y in zip(removed, noop))
    assert max(float((x - y).abs().max()) for x, y in zip(plain, noop)) > 1e-3  # a is felt
    amplified = _next(_set(model, 2.0), a)
    assert max(float((x - y).abs().max()) for x, y in zip(amplified, plain)) > 1e-3


def test_one_euler_step_scales_the_control_effect_w_times():
    """With one Euler step from x_0 = 0 the coarsest scale's sample is x_0 + v, so its control
    effect ``z(a) - z(a_null)`` under guidance w is exactly w times the unguided one."""
    model = _model(ode_steps=[1, 1, 1, 1])
    a, null = actions(1, 1, seed=8)[:, 0], torch.zeros(1, 2)
    base = _next(_set(model, 1.0), null)[0]
    effect = _next(model, a)[0] - base
    for w in (0.5, 2.0, 3.0):
        guided = _next(_set(model, w), a)[0] - base
        assert torch.allclose(guided, w * effect, atol=1e-5)
    assert float(effect.abs().max()) > 1e-3


def test_training_mode_samples_unguided():
    """Rollout-aware training (eq. 22) rolls the model out in training mode: no guidance there."""
    model = _model()
    a = actions(1, 1, seed=8)[:, 0]
    plain = _next(_set(model, 1.0).train(), a)
    guided = _next(_set(model, 3.0).train(), a)
    assert all(torch.equal(x, y) for x, y in zip(plain, guided))


def test_guidance_is_an_inference_override_and_is_validated():
    from sampo.core.config import ConfigError
    from sampo.world.persist import apply_inference_overrides

    model = _model()
    assert apply_inference_overrides(model, ["model.action_guidance=2.5"])
    assert model.cfg.action_guidance == 2.5
    with pytest.raises(ConfigError, match="action_guidance"):
        apply_inference_overrides(model, ["model.action_guidance=-1"])
    assert model.cfg.action_guidance == 2.5


def test_a_saved_model_without_the_key_loads_unguided(tmp_path):
    import json

    from sampo.world import WorldModel

    model = _model()
    model.save_pretrained(tmp_path)
    path = tmp_path / "world_model.json"
    meta = json.loads(path.read_text())
    meta["config"].pop("action_guidance")
    meta["config"].pop("action_guidance_scales")
    path.write_text(json.dumps(meta))
    loaded = WorldModel.from_pretrained(tmp_path).cfg
    assert loaded.action_guidance == 1.0 and loaded.action_guidance_scales == []


def test_action_free_models_and_the_noop_action_are_unchanged_by_guidance():
    model = _model(action_conditioned=False)
    lat = pyramid(1, TC, model.cfg.latent_channels, seed=5)
    plain = model.rollout(list(lat), None, horizon=2, seed=0, decode=False).latents
    model.cfg.action_guidance = 2.0
    guided = model.rollout(list(lat), None, horizon=2, seed=0, decode=False).latents
    assert all(torch.equal(x, y) for x, y in zip(plain, guided))
    model = _model()
    null = torch.zeros(1, 2)
    assert all(
        torch.equal(x, y)
        for x, y in zip(_next(_set(model, 1.0), null), _next(_set(model, 3.0), null))
    )


def test_guidance_on_chosen_scales_leaves_the_others_unguided():
    """``action_guidance_scales=[3]``: the coarser scales (generated first, blind to the finer
    ones) are the unguided samples; the finest differs."""
    model = _model()
    a = actions(1, 1, seed=8)[:, 0]
    plain = _next(_set(model, 1.0), a)
    model.cfg.action_guidance_scales = [3]
    fine = _next(_set(model, 2.0), a)
    assert all(torch.equal(x, y) for x, y in zip(plain[:3], fine[:3]))
    assert float((plain[3] - fine[3]).abs().max()) > 1e-3
    from sampo.core.config import ConfigError
    from sampo.world.persist import apply_inference_overrides

    with pytest.raises(ConfigError, match="action_guidance_scales"):
        apply_inference_overrides(model, ["model.action_guidance_scales=[4]"])
