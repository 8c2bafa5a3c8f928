"""The action objectives of eq. (16)-(18) state what the paper says, not only that they are finite:
the counterfactual hinge and its margin, the validity mask of eq. (16), and the set N of
near-null steps on which L_noop acts."""

from __future__ import annotations

import math
from types import SimpleNamespace

import torch

from sampo.world.control_losses import (
    control_energy,
    counterfactual_hinge,
    counterfactual_valid,
    noop_loss,
    noop_perturbation_rows,
)
from sampo.world.losses import world_model_loss
from sampo.world.renderer import VelocityOutput
from tests.world.testkit import actions, perturb, pyramid, tiny_model


def test_hinge_is_zero_beyond_the_margin_and_linear_inside_it():
    e_pos = torch.tensor([0.10, 0.10, 0.10, 0.30])
    e_neg = torch.tensor([0.20, 0.14, 0.10, 0.10])
    h = counterfactual_hinge(e_pos, e_neg, margin=0.05)
    # beyond the margin: 0; inside it: rho + e(a) - e(a~); the factual error being worse: larger
    assert torch.allclose(h, torch.tensor([0.0, 0.01, 0.05, 0.25]), atol=1e-7)
    assert torch.equal(counterfactual_hinge(e_pos, e_neg, margin=0.0)[:3], torch.zeros(3))


def test_validity_mask_needs_both_an_action_change_and_real_motion():
    a = torch.zeros(1, 4, 2)
    neg = torch.tensor([[[0.5, 0.0], [0.05, 0.0], [0.5, 0.0], [0.05, 0.0]]])  # ||a - a~||
    pooled = torch.zeros(1, 5, 3)
    pooled[0, 1:, 0] = torch.tensor([1.0, 1.0, 2.0, 2.0])  # motion on steps 0 and 2 only
    valid = counterfactual_valid(a, neg, pooled, delta_a=0.1, delta_z=0.05)
    assert valid.tolist() == [True, False, True, False]
    still = counterfactual_valid(a, neg, torch.zeros(1, 5, 3), 0.1, 0.05)
    assert not still.any()


def _out(residuals, blocks=None):
    return VelocityOutput(velocity=residuals, drift_velocity=residuals, control_residual=residuals,
                          block_control_energy=blocks)  # fmt: skip


def test_noop_loss_reads_only_the_near_null_steps_of_the_data():
    res = [torch.arange(4.0).view(4, 1, 1, 1) * torch.ones(4, 2, 1, 1)]  # energy i^2 at row i
    out = _out(res, blocks=torch.ones(4, 1))
    mask = torch.tensor([[False, True, False, True]])
    model = SimpleNamespace(cfg=SimpleNamespace(noop_perturb=0.0, noop_perturb_frac=0.5))
    h = torch.zeros(4, 1, 8)
    noop = noop_loss(model, out, mask, None, None, None, h, 4, None)
    assert noop.item() == (1 + 1 + 9 + 1) / 2  # rows 1 and 3, head plus block energy
    none = noop_loss(model, out, torch.zeros(1, 4, dtype=bool), None, None, None, h, 4, None)
    assert none is None and torch.equal(control_energy(out), torch.tensor([1.0, 2, 5, 10]))


def test_synthetic_near_null_commands_are_small_non_zero_and_on_a_fraction_of_rows():
    seen = {}

    def renderer(x_tau, tau, ctx, h, action, scale_ids):
        seen["action"], seen["rows"] = action, h.shape[0]
        return _out([action.sum(-1).view(-1, 1, 1, 1)])

    cfg = SimpleNamespace(noop_perturb=0.02, noop_perturb_frac=0.25, action_dim=2, num_scales=1)
    model = SimpleNamespace(cfg=cfg, renderer=renderer)
    m = 40
    x = [torch.zeros(m, 1, 1, 1)]
    g = torch.Generator().manual_seed(0)
    noop = noop_loss(model, None, None, x, torch.zeros(m, 1), x, torch.zeros(m, 1, 8), m, g)
    u = seen["action"]
    assert seen["rows"] == math.ceil(0.25 * m) and u.shape == (10, 2)
    assert (u.abs() <= 0.02).all() and (u != 0).all()  # near-null, never the exact no-op
    assert noop.item() > 0
    assert len(set(noop_perturbation_rows(m, 0.25, g, "cpu").tolist())) == 10  # distinct rows


def test_noop_objective_is_not_zero_by_construction_on_a_trained_like_model():
    model = perturb(tiny_model(lambda_noop=1.0, noop_perturb=0.02, noop_perturb_frac=0.5))
    z, a = pyramid(2, 3), actions(2, 2)
    near_null = torch.zeros(2, 2, dtype=torch.bool)
    _, terms = world_model_loss(model, z, a, noop_mask=near_null, generator=torch.Generator())
    assert terms["noop"] > 0  # from the synthetic near-null commands alone
    model.cfg.noop_perturb = 0.0
    _, terms = world_model_loss(model, z, torch.zeros_like(a), noop_mask=~near_null,
                                generator=torch.Generator())  # fmt: skip
    assert terms["noop"] == 0  # exact zeros: ACVF's residual vanishes by construction
