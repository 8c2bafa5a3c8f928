"""The coarser-scale condition z_{t+1}^{<s} of L_Flow: the model's own samples where
``coarse_generated`` asks for them (the paper's scheduled generated latents), and no coarse
condition at all with ``coarse_condition = "none"``."""

from __future__ import annotations

import pytest
import torch

from sampo.core.config import ConfigError
from sampo.world.coarse_condition import flow_coarse_condition, generated_coarse
from sampo.world.losses import history_windows
from tests.world.testkit import actions, perturb, pyramid, tiny_config, tiny_model


def _inputs(model, b=2, t=4):
    lat, act = pyramid(b, t), actions(b, t - 1)
    m = b * (t - 1)
    states = [h[:, : t - 1].reshape(m, -1) for h in model.planner(lat, act)]
    hist = [history_windows(z, model.cfg.renderer_history)[:, : t - 1].flatten(0, 1) for z in lat]
    x1 = [z[:, 1:].flatten(0, 1) for z in lat]
    return x1, hist, states, act.reshape(m, -1)


@torch.no_grad()
def test_generated_condition_is_the_models_own_coarse_to_fine_sample():
    # T = 0: x_0 = 0, so the sample does not depend on the generator's draws
    model = perturb(tiny_model(coarse_generated=1.0, sample_temperature=0.0), std=0.05)
    x1, hist, states, act = _inputs(model)
    cond = flow_coarse_condition(model, x1, hist, states, act, torch.Generator().manual_seed(0))
    own = generated_coarse(model, hist, states, act)
    # every transition takes the samples (p = 1), which are not the truth; the finest scale,
    # which conditions no other, stays the truth
    assert len(cond) == len(x1) and torch.equal(cond[-1], x1[-1])
    for k in range(len(x1) - 1):
        assert torch.equal(cond[k], own[k])
        assert (cond[k] - x1[k]).abs().max() > 1e-3
    # each scale is sampled conditioned on the coarser ones sampled before it (Algorithm 2)
    s = 2
    x0 = torch.zeros_like(x1[s])
    direct = model.sample_scale(x0, s, own[:s], hist[s], states[s], act, 2, "euler").x1
    assert torch.equal(direct, own[s])


@torch.no_grad()
def test_a_share_of_the_transitions_takes_samples_and_the_rest_the_truth():
    model = perturb(tiny_model(coarse_generated=0.5), std=0.05)
    x1, hist, states, act = _inputs(model, b=4, t=5)
    cond = flow_coarse_condition(model, x1, hist, states, act, torch.Generator().manual_seed(1))
    same = torch.stack([(c == x).flatten(1).all(1) for c, x in zip(cond[:-1], x1[:-1])])
    rows = same.all(0)  # a transition keeps every coarse scale true, or none
    assert torch.equal(rows, same.any(0))
    assert 0 < int(rows.sum()) < rows.numel()


def test_off_by_default_and_bounded():
    model = tiny_model()
    assert model.cfg.coarse_generated == 0.0 and model.cfg.coarse_condition == "next"
    x1, hist, states, act = _inputs(model)
    assert all(c is x for c, x in zip(flow_coarse_condition(model, x1, hist, states, act), x1))
    with pytest.raises(ConfigError, match="model.coarse_generated"):
        tiny_config(coarse_generated=1.5)
    with pytest.raises(ConfigError, match="model.coarse_condition"):
        tiny_config(coarse_condition="previous")
    with pytest.raises(ConfigError, match="model.coarse_fine_context: needs every scale"):
        tiny_config(coarse_fine_context=True, scales=[1, 2, 3, 8])  # 3 cells do not tile 8


def test_generated_condition_trains_every_scale():
    model = perturb(tiny_model(coarse_generated=0.5), std=0.05)
    lat, act = pyramid(2, 4), actions(2, 3)
    loss, terms = model.loss(lat, act, generator=torch.Generator().manual_seed(2))
    loss.backward()
    assert torch.isfinite(loss)
    grads = [p.grad for p in model.renderer.parameters() if p.grad is not None]
    assert grads and all(torch.isfinite(g).all() for g in grads)
    # the coarsest scale has no coarser condition: its flow error is the one without samples
    _, plain = perturb(tiny_model(), std=0.05).loss(
        lat, act, generator=torch.Generator().manual_seed(2)
    )
    assert torch.equal(terms["flow_s0"], plain["flow_s0"])
    # the finer scales are trained on the generated condition, not the truth
    finer = range(1, len(model.cfg.scales))
    assert all(not torch.equal(terms[f"flow_s{k}"], plain[f"flow_s{k}"]) for k in finer)


@torch.no_grad()
def test_no_coarse_condition_makes_a_scale_independent_of_the_coarser_ones():
    lat = pyramid(2, 3, seed=4)
    s, x = 3, torch.randn(2, 4, 8, 8)
    for mode, independent in (("none", True), ("next", False)):
        model = perturb(tiny_model(coarse_condition=mode), std=0.05).eval()
        hist = model.history_frames([lat[s][:, 0], lat[s][:, 1]])
        states = [h[:, -1] for h in model.predict_states([z[:, :2] for z in lat], actions(2, 1))]
        a = actions(2, 1)[:, 0]
        coarse = [[z[:, k] for z in lat[:s]] for k in (1, 2)]  # two different conditions
        v = [model.velocity(x, 0.5, s, c, hist, states[s], a).velocity[0] for c in coarse]
        assert torch.equal(v[0], v[1]) == independent


@torch.no_grad()
def test_fine_context_shows_a_coarse_scale_the_finest_cells_of_the_last_frame():
    """``coarse_fine_context``: a coarser scale's velocity reads z_t^S (space-to-depth onto its
    grid); the finest scale, and every scale of a model without the option, does not."""
    lat, a = pyramid(2, 3, seed=5), actions(2, 1)[:, 0]
    fine = [lat[-1][:, 1], lat[-1][:, 1] + torch.randn(lat[-1][:, 1].shape)]
    for on in (True, False):
        model = perturb(tiny_model(coarse_fine_context=on), std=0.05).eval()
        states = [h[:, -1] for h in model.predict_states([z[:, :2] for z in lat], actions(2, 1))]
        for s in (1, 3):
            hist = model.history_frames([lat[s][:, 0], lat[s][:, 1]])
            x, coarse = torch.randn_like(lat[s][:, 2]), [z[:, 2] for z in lat[:s]]
            v = [model.velocity(x, 0.5, s, coarse, hist, states[s], a, f).velocity[0] for f in fine]
            assert torch.equal(v[0], v[1]) == (not on or s == 3)
    s, model = 1, perturb(tiny_model(coarse_fine_context=True), std=0.05).eval()
    hist, x = model.history_frames([lat[s][:, 0], lat[s][:, 1]]), torch.randn_like(lat[s][:, 2])
    with pytest.raises(ValueError, match="coarse_fine_context: pass fine"):
        model.velocity(x, 0.5, s, [lat[0][:, 2]], hist, states[s], a)


def test_fine_context_starts_at_zero_and_learns():
    """The projection of z_t^S starts at zero (the model starts as the one without the option)
    and receives a gradient once the rest of the network has left its zero initialisation."""
    assert all(
        torch.equal(p, torch.zeros_like(p))
        for p in tiny_model(coarse_fine_context=True).renderer.fine_proj.parameters()
    )
    model = perturb(tiny_model(coarse_fine_context=True), std=0.05)
    with torch.no_grad():
        for p in model.renderer.fine_proj.parameters():
            p.zero_()
    loss, _ = model.loss(pyramid(2, 4), actions(2, 3), generator=torch.Generator().manual_seed(0))
    loss.backward()
    assert torch.isfinite(loss)
    assert all(p.grad.abs().max() > 0 for p in model.renderer.fine_proj.parameters())
