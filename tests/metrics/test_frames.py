"""PSNR / SSIM / video_metric: the formulas, their limits, and the two sample reductions."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from sampo.metrics.frames import PSNR_CAP_DB, anchored, psnr, ssim, video_metric


def _smooth_images(shape: tuple[int, ...], seed: int = 0) -> torch.Tensor:
    """Structured images in [0.1, 0.9]: blurred noise, so SSIM has structure to lose."""
    g = torch.Generator().manual_seed(seed)
    x = torch.rand(shape, generator=g, dtype=torch.float64)
    x = torch.nn.functional.avg_pool2d(x.reshape(-1, 1, *shape[-2:]), 5, 1, 2).reshape(shape)
    x = (x - x.amin()) / (x.amax() - x.amin())
    return 0.1 + 0.8 * x


def test_identical_images_give_capped_psnr_and_unit_ssim():
    x = _smooth_images((2, 4, 3, 32, 32))
    assert torch.all(psnr(x, x) == PSNR_CAP_DB)
    assert torch.all(torch.isinf(psnr(x, x, cap_db=None)))
    assert torch.allclose(ssim(x, x), torch.ones(2, 4, dtype=torch.float64), atol=1e-12)


def test_psnr_of_known_noise_matches_formula():
    g = torch.Generator().manual_seed(1)
    x = torch.full((5, 3, 16, 16), 0.5, dtype=torch.float64)
    delta = 0.05
    signs = torch.randint(0, 2, x.shape, generator=g).double() * 2 - 1
    # every pixel off by exactly delta: MSE = delta^2, PSNR = -20 log10(delta) = 26.0206 dB
    assert torch.allclose(
        psnr(x + delta * signs, x), torch.full((5,), -20 * math.log10(delta), dtype=torch.float64)
    )
    noise = 0.1 * torch.randn(x.shape, generator=g, dtype=torch.float64)
    y = (x + noise).clamp(0, 1)
    mse = ((y - x) ** 2).reshape(5, -1).mean(dim=1).numpy()
    np.testing.assert_allclose(psnr(y, x).numpy(), 10 * np.log10(1 / mse), rtol=1e-12)


def test_psnr_takes_float32_and_uint8():
    x = torch.randint(0, 256, (2, 3, 8, 8), dtype=torch.uint8)
    y = torch.randint(0, 256, (2, 3, 8, 8), dtype=torch.uint8)
    assert torch.allclose(psnr(x, y), psnr(x.float() / 255, y.float() / 255), atol=1e-4)


def test_ssim_decreases_with_noise():
    x = _smooth_images((3, 3, 48, 48))
    g = torch.Generator().manual_seed(2)
    noise = torch.randn(x.shape, generator=g, dtype=torch.float64)
    levels = [0.0, 0.02, 0.05, 0.1, 0.2]
    scores = [ssim((x + s * noise).clamp(0, 1), x).mean().item() for s in levels]
    assert scores[0] == pytest.approx(1.0)
    assert all(a > b for a, b in zip(scores, scores[1:])), scores
    assert scores[-1] < 0.5


def test_ssim_of_constant_images_is_the_luminance_term():
    # no variance: SSIM = (2 a b + C1) / (a^2 + b^2 + C1) with C1 = 0.01^2
    a, b = 0.3, 0.6
    x = torch.full((1, 1, 20, 20), a, dtype=torch.float64)
    y = torch.full((1, 1, 20, 20), b, dtype=torch.float64)
    c1 = 0.01**2
    assert ssim(x, y).item() == pytest.approx((2 * a * b + c1) / (a * a + b * b + c1), rel=1e-10)


def _ssim_reference(x: np.ndarray, y: np.ndarray) -> float:
    """Loop version of Wang et al.: Gaussian 11x11 / 1.5 window, 'valid' positions only."""
    r = np.arange(11) - 5
    w = np.exp(-(r[:, None] ** 2 + r[None, :] ** 2) / (2 * 1.5**2))
    w /= w.sum()
    c1, c2 = 0.01**2, 0.03**2
    vals = []
    for i in range(x.shape[0] - 10):
        for j in range(x.shape[1] - 10):
            px, py = x[i : i + 11, j : j + 11], y[i : i + 11, j : j + 11]
            mx, my = (w * px).sum(), (w * py).sum()
            vx, vy = (w * (px - mx) ** 2).sum(), (w * (py - my) ** 2).sum()
            cxy = (w * (px - mx) * (py - my)).sum()
            num = (2 * mx * my + c1) * (2 * cxy + c2)
            vals.append(num / ((mx**2 + my**2 + c1) * (vx + vy + c2)))
    return float(np.mean(vals))


def test_ssim_matches_a_direct_valid_window_computation_per_channel():
    x = _smooth_images((3, 15, 17), seed=3)
    g = torch.Generator().manual_seed(4)
    y = (x + 0.1 * torch.randn(x.shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    per_channel = [_ssim_reference(x[c].numpy(), y[c].numpy()) for c in range(3)]
    assert ssim(x, y).item() == pytest.approx(np.mean(per_channel), rel=1e-9)
    assert ssim(y, x).item() == pytest.approx(ssim(x, y).item(), rel=1e-12)


def test_metrics_refuse_bad_input():
    x = torch.rand(2, 3, 16, 16)
    with pytest.raises(ValueError, match="outside|in \\[0, 1\\]"):
        psnr(x * 2 - 1, x)  # a [-1, 1] image
    with pytest.raises(ValueError, match="NaN"):
        ssim(torch.full_like(x, float("nan")), x)
    with pytest.raises(ValueError, match="differ"):
        psnr(x, x[:1])
    with pytest.raises(ValueError, match="at least 11x11"):
        ssim(x[..., :8, :8], x[..., :8, :8])


def _noisy_samples(target: torch.Tensor, levels: list[float], seed: int = 5) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    samples = [
        (target + s * torch.randn(target.shape, generator=g, dtype=torch.float64)) for s in levels
    ]
    return torch.stack(samples).clamp(0, 1)  # (N, B, T, C, H, W)


def test_video_metric_mean_and_best_of_n():
    target = _smooth_images((2, 5, 3, 24, 24))  # (B, T, C, H, W)
    pred = _noisy_samples(target, [0.2, 0.02, 0.1])  # sample 1 is the best one for every clip
    for metric in ("psnr", "ssim"):
        per_sample = torch.stack([video_metric(p, target, metric) for p in pred])  # (N, B)
        mean = video_metric(pred, target, metric, reduce="mean")
        best = video_metric(pred, target, metric, reduce="best")
        assert mean.shape == best.shape == (2,)
        assert torch.allclose(mean, per_sample.mean(dim=0))
        assert torch.allclose(best, per_sample[1])
        assert torch.all(best > mean)


def test_video_metric_context_frames_are_excluded_unless_asked():
    target = _smooth_images((2, 6, 3, 16, 16))
    pred = _noisy_samples(target, [0.05, 0.1])
    pred[:, :, :2] = target[:, :2]  # the model copies its two context frames
    scored = video_metric(pred, target, "psnr", context_frames=2)
    assert torch.allclose(scored, video_metric(pred[:, :, 2:], target[:, 2:], "psnr"))
    with_context = video_metric(pred, target, "psnr", context_frames=2, include_context=True)
    assert torch.all(with_context > scored)  # copied frames score the 100 dB cap
    with pytest.raises(ValueError, match="no frames left"):
        video_metric(pred, target, "psnr", context_frames=6)


def test_video_metric_checks_shapes():
    target = torch.rand(2, 4, 3, 16, 16)
    with pytest.raises(ValueError, match="pred must be"):
        video_metric(torch.rand(3, 2, 5, 3, 16, 16), target)
    with pytest.raises(ValueError, match="reduce"):
        video_metric(target, target, reduce="median")


def test_results_do_not_depend_on_chunking():
    # 300 images span two internal chunks; each image's value must be its own
    x = _smooth_images((2, 150, 3, 16, 16), seed=6)
    g = torch.Generator().manual_seed(7)
    y = (x + 0.05 * torch.randn(x.shape, generator=g, dtype=torch.float64)).clamp(0, 1)
    for metric in (psnr, ssim):
        together = metric(x, y)
        assert together.shape == (2, 150)
        picks = [(0, 0), (1, 105), (1, 106), (1, 149)]  # flat 0, 255 | 256, 299: both chunks
        alone = torch.stack([metric(x[b, i], y[b, i]) for b, i in picks])
        assert torch.allclose(torch.stack([together[b, i] for b, i in picks]), alone)


def test_anchored_frames_turn_a_no_change_prediction_into_the_copy_last_baseline():
    g = torch.Generator().manual_seed(0)
    real = torch.rand(3, 3, 8, 8, generator=g)
    decoded = (real + 0.05 * torch.randn(3, 3, 8, 8, generator=g)).clamp(0, 1)  # lossy tokenizer
    # predicting the decoded last frame ("nothing moves") gives the real last frame back
    assert torch.allclose(anchored(decoded, real, decoded), real, atol=1e-6)
    # a perfect tokenizer leaves the decoded prediction as it is, for every rollout step
    pred = torch.rand(3, 4, 3, 8, 8, generator=g)
    assert torch.allclose(anchored(pred, real, real), pred)
    # the predicted change is kept: a region that brightens by 0.2 brightens the real frame
    moved = decoded.clone()
    moved[:, :, :2, :2] += 0.2
    out = anchored(moved.clamp(0, 1), real, decoded)
    delta = (moved.clamp(0, 1) - decoded)[:, :, :2, :2]
    assert torch.allclose(out[:, :, :2, :2], (real[:, :, :2, :2] + delta).clamp(0, 1), atol=1e-6)
    assert out.min() >= 0 and out.max() <= 1
    with pytest.raises(ValueError, match="differ"):
        anchored(pred, real, real[:, :, :4])
