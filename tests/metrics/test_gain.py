"""The action gain (ours): 1 for a model that copies the truth, 0 for one that stands still, 0.5
for one that moves half as far, on the pooled latent motion of AA_cos and on positions."""

from __future__ import annotations

import math

import pytest
import torch

from sampo.metrics.gain import action_gain, displacement_gain, projection_gain
from sampo.metrics.world import action_alignment
from sampo.world.pooling import LatentPool


def _pyramids(n: int = 16, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    scales = [1, 2, 4, 8]
    current = [torch.randn(n, 4, s, s, generator=g) for s in scales]
    target = [z + 0.5 * torch.randn(z.shape, generator=g) for z in current]
    return current, target


def _between(current, target, f: float):
    return [z + f * (t - z) for z, t in zip(current, target)]


@pytest.mark.parametrize("pool_side", [1, 2])
def test_gain_is_one_for_the_truth_zero_for_a_still_model_and_a_half_for_half_the_motion(
    pool_side,
):
    pooler = LatentPool([1, 2, 4, 8], 4, dim=32, pool_side=pool_side)
    current, target = _pyramids()
    for f in (1.0, 0.0, 0.5, -1.0):
        g = action_gain(pooler, current, _between(current, target, f), target, 0.0)
        assert g.mean == pytest.approx(f, abs=1e-6) and g.pairs == 4 * 16
        assert all(v == pytest.approx(f, abs=1e-6) for v in g.per_scale)
    # AA_cos cannot tell the half-way model from the truth; the gain can
    half = _between(current, target, 0.5)
    assert action_alignment(pooler, current, half, target, 0.0).mean == pytest.approx(1.0)


def test_gain_uses_the_steps_and_scales_of_aa_cos():
    pooler = LatentPool([1, 2, 4, 8], 4, dim=32, pool_side=2)
    current, target = _pyramids()
    target[0] = current[0].clone()  # nothing moves at the coarsest scale
    pred = _between(current, target, 0.5)
    g = action_gain(pooler, current, pred, target, 0.05)
    al = action_alignment(pooler, current, pred, target, 0.05)
    assert g.per_scale_pairs == al.per_scale_pairs and g.per_scale_pairs[0] == 0
    assert g.per_scale[0] is None and g.mean == pytest.approx(0.5)
    # motion across the true one does not count as gain
    d = torch.tensor([[1.0, 0.0], [2.0, 0.0]])
    assert projection_gain(torch.tensor([[0.0, 3.0], [1.0, 5.0]]), d).tolist() == [0.0, 0.5]
    with pytest.raises(ValueError, match="shape"):
        projection_gain(d, d[:1])


def test_displacement_gain_leaves_out_still_objects_and_lost_positions():
    start = torch.tensor([[0.0, 0.0], [10.0, 10.0], [5.0, 5.0], [0.0, 0.0]])
    true = torch.tensor([[8.0, 0.0], [10.0, 14.0], [5.0, 5.5], [0.0, 9.0]])  # 3rd barely moves
    half = start + 0.5 * (true - start)
    for pred, want in ((true, 1.0), (start, 0.0), (half, 0.5)):
        g = displacement_gain(start, pred, true, min_displacement=1.0)
        assert g.mean == pytest.approx(want) and g.pairs == 3
    lost = true.clone()
    lost[0] = math.nan  # the predicted object was not found
    g = displacement_gain(start, lost, true, 1.0)
    assert g.pairs == 2 and g.mean == pytest.approx(1.0)
    # a finder offset on predicted frames cancels against the prediction's own start
    offset = torch.tensor([3.0, -2.0])
    g = displacement_gain(start, half + offset, true, 1.0, predicted_start=start + offset)
    assert g.mean == pytest.approx(0.5)
    assert displacement_gain(start, start, start, 1.0).mean is None
    with pytest.raises(ValueError, match="predicted"):
        displacement_gain(start, true[:2], true, 1.0)
