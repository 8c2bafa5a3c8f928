"""ACVF (eq. 13-15, Algorithm 1): the control residual is structurally zero for the no-op action,
zero for every action at initialisation, and its gain is bounded by gamma_max."""

import torch

from sampo.world.acvf import ACVF, ActionEncoder
from tests.world.testkit import perturb, pyramid, tiny_model, train_steps


def _inputs(model, b=3, scale=2, seed=0):
    g = torch.Generator().manual_seed(seed)
    cfg = model.cfg
    side, c = cfg.scales[scale], cfg.latent_channels
    lat = pyramid(b, 2, c, seed=seed)
    x_tau = torch.randn(b, c, side, side, generator=g)
    coarse = [z[:, 1] for z in lat[:scale]]
    hist = lat[scale][:, :1]
    h = torch.randn(b, cfg.planner_dim, generator=g)
    tau = torch.rand(b, generator=g)
    return x_tau, tau, scale, coarse, hist, h


def _velocity(model, action, scale=2):
    x_tau, tau, s, coarse, hist, h = _inputs(model, scale=scale)
    return model.velocity(x_tau, tau, s, coarse, hist, h, action)


def test_psi_vanishes_at_zero():
    psi = perturb(ActionEncoder(3, 16), std=1.0)
    assert torch.equal(psi(torch.zeros(5, 3)), torch.zeros(5, 16))
    assert psi(torch.ones(5, 3)).abs().sum() > 0


def test_control_residual_is_exactly_zero_for_the_noop_at_init_and_after_training():
    model = tiny_model(lambda_noop=0.0)  # nothing pushes the residual down
    zero = torch.zeros(3, 2)
    for stage in ("init", "trained"):
        if stage == "trained":
            train_steps(model, 8)
            eta = [m.eta for m in model.modules() if isinstance(m, ACVF)]
            assert all(e.abs().min() > 0 for e in eta), "training must move every eta_s"
        for scale in range(model.cfg.num_scales):
            out = _velocity(model, zero, scale)
            assert torch.equal(out.control_residual[0], torch.zeros_like(out.velocity[0]))
            assert torch.equal(out.block_control_energy, torch.zeros_like(out.block_control_energy))
            assert torch.equal(out.velocity[0], out.drift_velocity[0])
    # ... while a real action now does move the velocity through the residual
    act = torch.tensor([[0.5, -0.7]] * 3)
    assert _velocity(model, act).control_residual[0].abs().max() > 1e-6


def test_control_residual_is_zero_for_every_action_at_init():
    model = tiny_model()
    a1, a2 = torch.randn(3, 2) * 3, torch.randn(3, 2) * 3
    o1, o2 = _velocity(model, a1), _velocity(model, a2)
    assert torch.equal(o1.control_residual[0], torch.zeros_like(o1.velocity[0]))
    assert torch.equal(o1.velocity[0], o2.velocity[0])  # eta_s = 0: the action has no effect yet


def test_gain_is_bounded_by_gamma_max():
    acvf = ACVF(8, 4, 6, 5, num_scales=2, gamma_max=0.3, basis_init=0.02, mask_hidden=4)
    with torch.no_grad():
        acvf.w_g.weight.mul_(1e4)
    g = acvf.gain(torch.randn(100, 6) * 100)
    assert g.abs().max() <= 0.3 + 1e-7
    assert g.abs().max() > 0.29  # saturated, not trivially small


def test_drift_is_action_free_when_acvf_is_only_in_the_head():
    model = perturb(tiny_model(acvf_in_blocks=False))
    a, b = torch.randn(3, 2), torch.randn(3, 2)
    oa, ob, o0 = _velocity(model, a), _velocity(model, b), _velocity(model, torch.zeros(3, 2))
    assert torch.allclose(oa.drift_velocity[0], ob.drift_velocity[0], atol=1e-6)
    # the whole action effect is the control residual: v(a) - v(a_0) = Delta v_ctrl(a)
    diff = oa.velocity[0] - o0.velocity[0]
    assert torch.allclose(diff, oa.control_residual[0], atol=1e-6)
    assert diff.abs().max() > 1e-4


def test_passive_baselines_have_no_control_residual_but_use_the_action():
    for mode in ("concat", "adaln", "crossattn"):
        model = perturb(tiny_model(action_mode=mode))
        oa, ob = _velocity(model, torch.randn(3, 2)), _velocity(model, torch.randn(3, 2))
        assert oa.control_residual is None and oa.drift_velocity is None
        assert (oa.velocity[0] - ob.velocity[0]).abs().max() > 1e-4, mode
