"""LPIPS with the real v0.1 networks: the published example values and the metric's properties.

Needs the converted weights (`sampo setup-metrics`); without them these tests fail with that hint.
"""

from __future__ import annotations

import pytest
import torch

from sampo.metrics.frames import video_metric
from sampo.metrics.lpips import lpips, normalize_channels


def test_lpips_alex_reproduces_the_published_values(lpips_images):
    # The LPIPS repository's example: lpips_2imgs.py with alex, v0.1 gives 0.722 and 0.138.
    d0 = lpips(lpips_images["ref"], lpips_images["p0"], net="alex").item()
    d1 = lpips(lpips_images["ref"], lpips_images["p1"], net="alex").item()
    assert d0 == pytest.approx(0.722, abs=0.002)
    assert d1 == pytest.approx(0.138, abs=0.002)


@pytest.mark.parametrize("net", ["alex", "vgg"])
def test_lpips_properties(lpips_images, net):
    ref, p0, p1 = lpips_images["ref"], lpips_images["p0"], lpips_images["p1"]
    assert lpips(ref, ref, net=net).item() == 0.0
    d_ref_p1 = lpips(ref, p1, net=net).item()
    assert 0.0 < d_ref_p1 < lpips(ref, p0, net=net).item()  # both nets find p1 closer to ref
    assert lpips(p1, ref, net=net).item() == pytest.approx(d_ref_p1, rel=1e-5)  # symmetric
    signed = lpips(ref * 2 - 1, p1 * 2 - 1, net=net, value_range="[-1,1]").item()
    assert signed == pytest.approx(d_ref_p1, rel=1e-5)


def test_lpips_batches_over_leading_dims(lpips_images):
    x = torch.stack([lpips_images["ref"], lpips_images["p0"], lpips_images["p1"]])  # (3, 3, H, W)
    y = torch.stack([lpips_images["p0"], lpips_images["p1"], lpips_images["ref"]])
    pairs = lpips(x.view(1, 3, *x.shape[1:]), y.view(1, 3, *y.shape[1:]), batch_size=2)
    assert pairs.shape == (1, 3)
    single = torch.stack([lpips(a, b) for a, b in zip(x, y)])
    assert torch.allclose(pairs[0], single, atol=1e-6)


def test_lpips_best_of_n_picks_the_closest_sample(lpips_images):
    ref, p0, p1 = lpips_images["ref"], lpips_images["p0"], lpips_images["p1"]
    target = ref.expand(2, 1, 3, *ref.shape[1:])  # (B=2, T=1, 3, H, W)
    pred = torch.stack([p0.expand_as(target), p1.expand_as(target)])  # (N=2, B, T, 3, H, W)
    best = video_metric(pred, target, "lpips", reduce="best")
    mean = video_metric(pred, target, "lpips", reduce="mean")
    d0, d1 = lpips(ref, p0).item(), lpips(ref, p1).item()
    assert torch.allclose(best, torch.full((2,), d1, dtype=torch.float64), atol=1e-6)
    assert torch.allclose(mean, torch.full((2,), (d0 + d1) / 2, dtype=torch.float64), atol=1e-6)


def test_normalize_channels_gives_unit_vectors():
    f = torch.randn(2, 7, 4, 5)
    n = normalize_channels(f).pow(2).sum(dim=1)
    assert torch.allclose(n, torch.ones(2, 4, 5), atol=1e-5)


def test_lpips_refuses_bad_input(lpips_images):
    ref = lpips_images["ref"]
    with pytest.raises(ValueError, match="outside value_range"):
        lpips(ref * 2 - 1, ref)  # [-1, 1] data passed as [0, 1]
    with pytest.raises(ValueError, match="at least"):
        lpips(ref[:, :16, :16], ref[:, :16, :16])
    with pytest.raises(ValueError, match="net"):
        lpips(ref, ref, net="squeeze")
