"""FVD: the Fréchet distance, the TF1 resize, TF "SAME" padding, and the original example's value.

The I3D tests need the converted weights (`sampo setup-metrics`) and fail with that hint without.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sampo.core.precision import bf16_supported
from sampo.metrics.fvd import (
    frechet_distance,
    fvd,
    gaussian_stats,
    i3d_features,
    preprocess,
    tf1_bilinear_matrix,
)
from sampo.metrics.i3d import same_padding


def _random_cov(d: int, rng: np.random.Generator, rank: int | None = None) -> np.ndarray:
    a = rng.normal(size=(d, rank or d))
    return a @ a.T / (rank or d)


def test_frechet_distance_of_identical_gaussians_is_zero():
    rng = np.random.default_rng(0)
    mu, s = rng.normal(size=6), _random_cov(6, rng)
    assert frechet_distance(mu, s, mu, s) == pytest.approx(0.0, abs=1e-9)


def test_frechet_distance_diagonal_closed_form():
    rng = np.random.default_rng(1)
    mu1, mu2 = rng.normal(size=5), rng.normal(size=5)
    a, b = rng.uniform(0.1, 2, size=5), rng.uniform(0.1, 2, size=5)
    expected = ((mu1 - mu2) ** 2).sum() + ((np.sqrt(a) - np.sqrt(b)) ** 2).sum()
    assert frechet_distance(mu1, np.diag(a), mu2, np.diag(b)) == pytest.approx(expected, rel=1e-10)


def test_frechet_distance_matches_trace_sqrt_of_product_for_full_covariances():
    # tr((S1 S2)^1/2) = sum sqrt(eigenvalues of S1 S2), a formula our code does not use
    rng = np.random.default_rng(2)
    s1, s2 = _random_cov(8, rng), _random_cov(8, rng)
    mu1, mu2 = rng.normal(size=8), rng.normal(size=8)
    eig = np.linalg.eigvals(s1 @ s2).real
    expected = ((mu1 - mu2) ** 2).sum() + np.trace(s1 + s2) - 2 * np.sqrt(eig).sum()
    assert frechet_distance(mu1, s1, mu2, s2) == pytest.approx(expected, rel=1e-8)
    assert frechet_distance(mu2, s2, mu1, s1) == pytest.approx(expected, rel=1e-8)


def test_frechet_distance_with_fewer_samples_than_dimensions_is_stable():
    # 16 videos, 400 features: rank-deficient covariances, where sqrtm of S1 S2 goes complex
    rng = np.random.default_rng(3)
    f1, f2 = rng.normal(size=(16, 400)), rng.normal(size=(16, 400)) + 0.5
    d12 = frechet_distance(*gaussian_stats(f1), *gaussian_stats(f2))
    d21 = frechet_distance(*gaussian_stats(f2), *gaussian_stats(f1))
    assert np.isfinite(d12) and d12 > 0
    assert d12 == pytest.approx(d21, rel=1e-8)
    assert frechet_distance(*gaussian_stats(f1), *gaussian_stats(f1)) == pytest.approx(0, abs=1e-6)


def test_gaussian_stats_divisor():
    f = np.random.default_rng(4).normal(size=(10, 3))
    mu, s1 = gaussian_stats(f)
    _, s0 = gaussian_stats(f, ddof=0)
    np.testing.assert_allclose(mu, f.mean(axis=0))
    np.testing.assert_allclose(s1, np.cov(f, rowvar=False))  # N - 1, as tf-gan / original FVD
    np.testing.assert_allclose(s0, np.cov(f, rowvar=False, bias=True))
    with pytest.raises(ValueError, match="N > 1"):
        gaussian_stats(f[:1])


def test_tf1_resize_samples_at_scaled_positions_without_half_pixel_offset():
    m = tf1_bilinear_matrix(4, 8).numpy()
    row = np.arange(4.0)
    # TF1 resize_bilinear(align_corners=False): out[i] = in at i * 4 / 8, clamped at the end
    np.testing.assert_allclose(m @ row, [0, 0.5, 1, 1.5, 2, 2.5, 3, 3])
    np.testing.assert_allclose(m.sum(axis=1), 1.0)
    np.testing.assert_allclose(tf1_bilinear_matrix(5, 5).numpy(), np.eye(5))


def test_preprocess_scales_to_signed_range_and_accepts_uint8():
    v8 = torch.randint(0, 256, (1, 9, 3, 16, 16), dtype=torch.uint8)
    x = preprocess(v8)
    assert x.shape == (1, 3, 9, 224, 224)
    assert x.min() >= -1 and x.max() <= 1
    assert torch.allclose(x, preprocess(v8.float() / 255), atol=1e-6)
    with pytest.raises(ValueError, match="expected float in \\[0, 1\\]"):
        preprocess(v8.float())  # [0, 255] floats are a mistake


@pytest.mark.parametrize(
    ("size", "kernel", "stride", "expected"),
    [
        (224, 7, 2, (2, 3)),
        (15, 7, 2, (3, 3)),
        (112, 3, 2, (0, 1)),
        (8, 3, 1, (1, 1)),
        (7, 2, 2, (0, 1)),
    ],
)
def test_tf_same_padding(size, kernel, stride, expected):
    assert same_padding(size, kernel, stride) == expected


def test_i3d_needs_nine_frames():
    with pytest.raises(ValueError, match="at least 9 frames"):
        i3d_features(torch.zeros(2, 8, 3, 32, 32))


@pytest.mark.slow
def test_fvd_of_the_original_example():
    # frechet_video_distance_example.py: 16 videos of all 0 vs 16 of all 255, 15 frames at
    # 64x64. The TF original prints about 131; independent ports report 131-134.
    zeros = torch.zeros(16, 15, 3, 64, 64, dtype=torch.uint8)
    value = fvd(zeros, torch.full_like(zeros, 255), batch_size=16)
    assert 130.5 < value < 134.5


def test_bf16_features_stay_close_to_fp32():
    if not bf16_supported("cpu"):
        pytest.skip("this CPU has no native bf16")
    videos = torch.zeros(2, 9, 3, 32, 32, dtype=torch.uint8)
    videos[1] = 255
    f32 = i3d_features(videos, precision="fp32")
    f16 = i3d_features(videos, precision="bf16")
    assert torch.allclose(f16, f32, atol=0.1 * f32.abs().max().item())
    # a constant video has zero covariance: FVD of these one-video sets is ||mu_0 - mu_255||^2
    d32, d16 = ((f[0] - f[1]).pow(2).sum().item() for f in (f32, f16))
    assert d16 == pytest.approx(d32, rel=0.02)
