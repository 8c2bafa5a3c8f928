"""Per-frame fidelity metrics (PSNR, SSIM, LPIPS) and the two ways papers reduce them over samples.

Images are tensors ``(..., C, H, W)`` with values in [0, 1] (float; uint8 is read as [0, 255]);
a video batch is ``(B, T, C, H, W)``. Metrics are computed per frame, in float64 for PSNR / SSIM.

Video-prediction papers report either the mean over all sampled futures, or the best of N
samples per clip (the stochastic-prediction convention of SV2P / SVG / SAVP: a model that covers
the true future with one of its samples scores well). :func:`video_metric` does both, and says
whether the context (conditioning) frames, which a model usually copies, are scored.
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import torch
import torch.nn.functional as F

from sampo.metrics.lpips import lpips

PSNR_CAP_DB = 100.0
SSIM_WINDOW = 11
SSIM_SIGMA = 1.5
SSIM_K1, SSIM_K2 = 0.01, 0.03
METRICS = ("psnr", "ssim", "lpips")
HIGHER_IS_BETTER = {"psnr": True, "ssim": True, "lpips": False}
CHUNK_IMAGES = 256


def _as_unit(x: torch.Tensor, name: str) -> torch.Tensor:
    """float64 copy in [0, 1]: uint8 is divided by 255, floats must already be in [0, 1]."""
    if x.dtype == torch.uint8:
        return x.double() / 255.0
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a float tensor in [0, 1] or uint8, got {x.dtype}")
    x = x.double()
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")
    if x.numel() and (x.min() < -1e-3 or x.max() > 1.0 + 1e-3):
        raise ValueError(
            f"{name} has values in [{x.min():.3f}, {x.max():.3f}]; images must be in [0, 1]"
        )
    return x


def anchored(
    pred: torch.Tensor, last_real: torch.Tensor, last_decoded: torch.Tensor
) -> torch.Tensor:
    """Context-anchored frames ``clamp(x_t + D(z^_{t+k}) - D(z_t), 0, 1)``: the decoded change
    that the model predicts from the last context latent ``z_t``, added to the real last context
    frame ``x_t``. Images in [0, 1]; ``pred (B, ..., C, H, W)``, the two others ``(B, C, H, W)``.

    A prediction of "no change" (``z^ = z_t``) gives back ``x_t`` exactly, the copy-last-frame
    baseline, so an anchored frame differs from that baseline only by what the model predicts;
    with a perfect tokenizer (``D(z_t) = x_t``) it is the plain decoded frame. It also removes the
    tokenizer's reconstruction error wherever the model predicts nothing moves.
    """
    if last_real.shape != last_decoded.shape:
        shapes = f"{tuple(last_real.shape)} and {tuple(last_decoded.shape)}"
        raise ValueError(f"last_real and last_decoded shapes {shapes} differ")
    offset = last_real.float() - last_decoded.float()
    while offset.dim() < pred.dim():
        offset = offset.unsqueeze(1)
    return (pred.float() + offset).clamp(0.0, 1.0)


def _per_image(
    fn: Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    pred: torch.Tensor,
    target: torch.Tensor,
) -> torch.Tensor:
    """``fn`` on float64 [0, 1] chunks ``(M, C, H, W) -> (M,)`` over all leading dims.

    Chunks of ``CHUNK_IMAGES`` bound the float64 working memory for large sample sets.
    """
    if pred.shape != target.shape:
        raise ValueError(f"pred {tuple(pred.shape)} and target {tuple(target.shape)} differ")
    if pred.dim() < 3:
        raise ValueError(f"expected images (..., C, H, W), got shape {tuple(pred.shape)}")
    lead, image = pred.shape[:-3], pred.shape[-3:]
    p, t = pred.reshape(-1, *image), target.reshape(-1, *image)  # (M, C, H, W)
    out = [
        fn(_as_unit(p[i : i + CHUNK_IMAGES], "pred"), _as_unit(t[i : i + CHUNK_IMAGES], "target"))
        for i in range(0, len(p), CHUNK_IMAGES)
    ]
    return torch.cat(out).reshape(lead) if out else torch.zeros(lead, dtype=torch.float64)


def psnr(
    pred: torch.Tensor, target: torch.Tensor, cap_db: float | None = PSNR_CAP_DB
) -> torch.Tensor:
    """PSNR per image in dB: ``10 log10(1 / MSE)``, MSE over (C, H, W); ``(..., C, H, W) -> (...)``.

    The peak is 1 (images in [0, 1]). Identical images (MSE = 0) give ``inf``; by default the
    value is capped at ``cap_db`` = 100 dB (an MSE of 1e-10) so that averages stay finite. Pass
    ``cap_db=None`` to get ``inf``.
    """

    def one(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        mse = (p - t).pow(2).mean(dim=(1, 2, 3))  # (M,)
        return 10.0 * torch.log10(1.0 / mse)  # inf where mse == 0

    db = _per_image(one, pred, target)
    return db if cap_db is None else db.clamp(max=cap_db)


@functools.lru_cache(maxsize=4)
def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA) -> torch.Tensor:
    """Normalised 2-D Gaussian window ``(size, size)``, float64."""
    r = torch.arange(size, dtype=torch.float64) - (size - 1) / 2
    g = torch.exp(-(r**2) / (2 * sigma**2))
    g = g / g.sum()
    return torch.outer(g, g)


def ssim(pred: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """SSIM (Wang et al. 2004, eq. 13) per image; ``(..., C, H, W) -> (...)``, 1 = identical.

    Local means, variances and covariance are Gaussian-weighted (11x11 window, sigma = 1.5,
    weights sum to 1; population statistics, no N/(N-1) correction), with
    ``C1 = (0.01 L)^2``, ``C2 = (0.03 L)^2`` and L = 1. The window is applied as a 'valid'
    convolution, no padding: only the (H - 10) x (W - 10) positions where it fits are scored,
    as in the original MATLAB ``ssim_index`` (and skimage with ``gaussian_weights=True``, which
    crops the borders). The reference code's automatic downsampling of large images is not done.
    Colour images: the SSIM map is computed per channel and averaged over channels and positions
    (equal to the mean of the per-channel SSIMs). Images must be at least 11x11.
    """
    h, w = pred.shape[-2:]
    if h < SSIM_WINDOW or w < SSIM_WINDOW:
        raise ValueError(f"SSIM needs images of at least {SSIM_WINDOW}x{SSIM_WINDOW}, got {h}x{w}")
    return _per_image(_ssim_chunk, pred, target)


def _ssim_chunk(p: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """SSIM of float64 images ``(M, C, H, W) -> (M,)``."""
    m, c, h, w = p.shape
    p, t = p.reshape(m * c, 1, h, w), t.reshape(m * c, 1, h, w)  # each channel its own image
    win = gaussian_window().to(p.device).view(1, 1, SSIM_WINDOW, SSIM_WINDOW)
    x = torch.cat([p, t, p * p, t * t, p * t], dim=1)  # (M C, 5, H, W)
    stats = F.conv2d(x, win.expand(5, 1, -1, -1), groups=5)  # 'valid': (M C, 5, H - 10, W - 10)
    mu_p, mu_t, e_pp, e_tt, e_pt = stats.unbind(dim=1)
    var_p, var_t, cov = e_pp - mu_p**2, e_tt - mu_t**2, e_pt - mu_p * mu_t
    c1, c2 = SSIM_K1**2, SSIM_K2**2
    ssim_map = ((2 * mu_p * mu_t + c1) * (2 * cov + c2)) / (
        (mu_p**2 + mu_t**2 + c1) * (var_p + var_t + c2)
    )
    return ssim_map.reshape(m, -1).mean(dim=1)  # over channels and positions


def frame_metric(pred: torch.Tensor, target: torch.Tensor, metric: str, **kwargs) -> torch.Tensor:
    """One of ``psnr`` / ``ssim`` / ``lpips`` per image; ``(..., 3, H, W) -> (...)``.

    ``kwargs`` go to the metric (``cap_db`` for PSNR; ``net``, ``batch_size`` for LPIPS).
    """
    if metric == "psnr":
        return psnr(pred, target, **kwargs)
    if metric == "ssim":
        return ssim(pred, target, **kwargs)
    if metric == "lpips":
        return lpips(pred, target, value_range="[0,1]", **kwargs).double()
    raise ValueError(f"unknown metric {metric!r}; choose one of {METRICS}")


def video_metric(
    pred: torch.Tensor,
    target: torch.Tensor,
    metric: str = "psnr",
    reduce: str = "mean",
    context_frames: int = 0,
    include_context: bool = False,
    **kwargs,
) -> torch.Tensor:
    """A frame metric of sampled video futures against the truth, one value per clip ``(B,)``.

    Args:
        pred: ``(N, B, T, C, H, W)``, N sampled futures per clip (``(B, T, C, H, W)`` is N = 1).
        target: ``(B, T, C, H, W)``, the true clips.
        metric: "psnr", "ssim" or "lpips".
        reduce: "mean" (average over the N samples) or "best" (per clip, the sample with the
            best time-averaged value: highest PSNR / SSIM, lowest LPIPS; each metric picks its
            own best sample).
        context_frames: how many leading frames of each clip are conditioning frames.
        include_context: score those frames too (default False: only predicted frames count).
        kwargs: passed to the metric (e.g. ``cap_db``, ``net``).

    Returns:
        ``(B,)`` float64: per clip, the metric averaged over the scored frames, then reduced
        over samples. Average it over clips for the usual table entry.
    """
    if reduce not in ("mean", "best"):
        raise ValueError(f"reduce must be 'mean' or 'best', got {reduce!r}")
    if metric not in METRICS:
        raise ValueError(f"unknown metric {metric!r}; choose one of {METRICS}")
    if pred.dim() == target.dim():
        pred = pred.unsqueeze(0)
    if target.dim() != 5 or pred.shape[1:] != target.shape:
        raise ValueError(
            f"pred must be (N, B, T, C, H, W) and target (B, T, C, H, W) with matching B, T, C, "
            f"H, W; got {tuple(pred.shape)} and {tuple(target.shape)}"
        )
    t = target.shape[1]
    if not 0 <= context_frames <= t:
        raise ValueError(f"context_frames={context_frames} out of range for T={t}")
    start = 0 if include_context else context_frames
    if start >= t:
        raise ValueError(f"no frames left to score (T={t}, context_frames={context_frames})")
    target = target[:, start:]
    per_sample = torch.stack(  # (N, B): per sample and clip, the mean over scored frames
        [frame_metric(sample[:, start:], target, metric, **kwargs).mean(dim=-1) for sample in pred]
    )
    if reduce == "mean":
        return per_sample.mean(dim=0)
    best = per_sample.max(dim=0) if HIGHER_IS_BETTER[metric] else per_sample.min(dim=0)
    return best.values
