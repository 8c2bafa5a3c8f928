"""The motion-weighted flow loss (ours, sampo.world.motion_weight): off it is eq. (12) unchanged,
its weights average one, and a cell that moves weighs more than a still one in proportion to the
change."""

from __future__ import annotations

import pytest
import torch

from sampo.world.losses import world_model_loss
from sampo.world.motion_weight import motion_weights, weighted_mse
from tests.world.testkit import actions, pyramid, tiny_model


def test_weights_average_one_and_grow_with_the_change_of_a_cell():
    last = torch.zeros(2, 3, 4, 4)
    nxt = last.clone()
    nxt[0, :, 1, 2] = 1.0  # one cell moves a little, another moves twice as far
    nxt[1, :, 3, 0] = 2.0
    w = motion_weights(nxt, last, beta=4.0)
    assert w.shape == (2, 1, 4, 4)
    assert torch.isclose(w.mean(), torch.tensor(1.0))
    still = w[0, 0, 0, 0]
    assert torch.isclose(still, torch.tensor(1 / 5))  # (1 + 0) / (1 + beta)
    assert w[1, 0, 3, 0] > w[0, 0, 1, 2] > still
    # in proportion: the extra weight of the far cell is twice that of the near one
    assert torch.isclose(w[1, 0, 3, 0] - still, 2 * (w[0, 0, 1, 2] - still))
    assert torch.equal(motion_weights(nxt, last, beta=0.0), torch.ones(2, 1, 4, 4))


def test_weighted_mse_with_unit_weights_is_the_plain_per_sample_error():
    a, b = torch.randn(3, 2, 4, 4), torch.randn(3, 2, 4, 4)
    plain = (a - b).pow(2).flatten(1).mean(1)
    assert torch.allclose(weighted_mse(a, b, torch.ones(3, 1, 4, 4)), plain)
    with pytest.raises(ValueError, match="differ in shape"):
        motion_weights(a, b[:, :1], beta=1.0)


def test_flow_loss_off_is_unchanged_and_on_it_reweights_the_flow_term_only():
    z, a = pyramid(2, 3), actions(2, 2)

    def terms(**kw):
        model = tiny_model(**kw)
        _, t = world_model_loss(model, z, a, generator=torch.Generator().manual_seed(0))
        return t

    base, zero, on = terms(), terms(flow_motion_weight=0.0), terms(flow_motion_weight=8.0)
    assert torch.equal(base["flow"], zero["flow"])
    assert not torch.isclose(on["flow"], base["flow"])
    for s in range(len(z)):  # the per-scale diagnostics stay the unweighted errors
        assert torch.equal(on[f"flow_s{s}"], base[f"flow_s{s}"])
