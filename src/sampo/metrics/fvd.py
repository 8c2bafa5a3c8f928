"""Fréchet Video Distance (Unterthiner et al. 2018), following the original TF implementation.

    FVD = ||mu_r - mu_g||^2 + tr(S_r + S_g - 2 (S_r^1/2 S_g S_r^1/2)^1/2)

where (mu, S) are the mean and covariance of I3D features of the real and generated videos. The
protocol of the original code: frames resized bilinearly to 224x224 (TF1 ``resize_bilinear``,
no half-pixel centres), values scaled to [-1, 1], the Kinetics-400 I3D of TF-hub
(:mod:`sampo.metrics.i3d`), the 400 logits averaged over time as the feature, covariances
with divisor N - 1 (as tf-gan's ``frechet_classifier_distance_from_activations``), all in
float64. The matrix square root is taken through symmetric eigendecompositions (no scipy): the
trace term is ``sum_i sqrt(max(lambda_i, 0))`` over the eigenvalues of ``S_r^1/2 S_g S_r^1/2``,
which is symmetric PSD, so rank-deficient covariances (fewer videos than 400) are handled
without the complex parts that ``scipy.linalg.sqrtm`` of ``S_r S_g`` produces.

Choices that change FVD across papers, which a report must state:

- the number of videos (FVD is biased upward for small N: 16 vs 256 vs 2048 videos give very
  different numbers for the same model), and the ratio of generated to real videos (e.g. 1
  sample per real clip, or 100 samples per clip pooled);
- the covariance divisor (N - 1 here, ``ddof=1``; some ports use N);
- whether the context (conditioning) frames are part of the evaluated clips. By default they are
  (``include_context=True``), as is common for BAIR (1 context + 15 predicted frames scored as
  16-frame clips); pass ``context_frames`` and ``include_context=False`` to score the predicted
  frames only (at least 9 frames must remain for I3D);
- clip length and frame rate, the source resolution before resizing, and the resize filter.

Speed: I3D on CPU is the cost. :func:`i3d_features` batches videos under ``torch.no_grad``;
``precision="bf16"`` runs the I3D trunk in bfloat16 where the CPU / GPU supports it natively
(somewhat faster on CPUs with AMX; within 1% of FVD on the regression example). The default
fp32 is the reference and what published numbers should use.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager

import numpy as np
import torch
from tqdm import tqdm

from sampo.core.indexing import batch_slices
from sampo.core.precision import bf16_supported
from sampo.metrics.i3d import MIN_FRAMES, get_i3d

I3D_SIZE = 224
PRECISIONS = ("fp32", "bf16", "auto")
Array = torch.Tensor | np.ndarray


def tf1_bilinear_matrix(n_in: int, n_out: int) -> torch.Tensor:
    """Interpolation matrix ``(n_out, n_in)`` of TF1 ``resize_bilinear(align_corners=False)``.

    Output pixel ``i`` samples the input at ``i * n_in / n_out`` (no half-pixel offset), clamped
    at the last pixel, as the original FVD code's resize does.
    """
    src = torch.arange(n_out, dtype=torch.float64) * (n_in / n_out)
    lo = src.floor().long().clamp(max=n_in - 1)
    hi = (lo + 1).clamp(max=n_in - 1)
    frac = src - lo.double()
    m = torch.zeros(n_out, n_in, dtype=torch.float64)
    m[torch.arange(n_out), lo] += 1.0 - frac
    m[torch.arange(n_out), hi] += frac
    return m


def preprocess(videos: torch.Tensor) -> torch.Tensor:
    """``(N, T, 3, H, W)`` uint8 [0, 255] or float [0, 1] -> I3D input ``(N, 3, T, 224, 224)``.

    TF1 bilinear resize to 224x224, then ``2 x - 1`` to [-1, 1].
    """
    v = _as_unit_float(videos, "videos")
    n, t, c, h, w = v.shape
    rh = tf1_bilinear_matrix(h, I3D_SIZE).to(v)  # (224, H)
    rw = tf1_bilinear_matrix(w, I3D_SIZE).to(v)  # (224, W)
    v = torch.einsum("ih,ntchw,jw->nctij", rh, v, rw)  # (N, 3, T, 224, 224)
    return v * 2.0 - 1.0


def _use_bf16(precision: str, device: torch.device) -> bool:
    if precision not in PRECISIONS:
        raise ValueError(f"precision must be one of {PRECISIONS}, got {precision!r}")
    if precision == "fp32":
        return False
    supported = bf16_supported(device.type)
    if precision == "bf16" and not supported:
        raise RuntimeError(f"bf16 is not supported on {device}; use precision='fp32'")
    return supported


@torch.no_grad()
def i3d_features(
    videos: torch.Tensor,
    batch_size: int = 8,
    precision: str = "fp32",
    device: str | torch.device | None = None,
    progress: bool = False,
    cache_dir: str | os.PathLike | None = None,
) -> torch.Tensor:
    """I3D features of videos ``(N, T, 3, H, W)`` (uint8 or float in [0, 1]) -> ``(N, 400)`` fp64.

    ``T >= 9``. ``precision``: "fp32" (reference), "bf16" (bfloat16 trunk, error if unsupported) or
    "auto" (bf16 where supported). Videos are processed ``batch_size`` at a time on ``device``
    (default: the videos' device).
    """
    if videos.dim() != 5 or videos.shape[2] != 3:
        raise ValueError(f"videos must be (N, T, 3, H, W), got {tuple(videos.shape)}")
    if videos.shape[1] < MIN_FRAMES:
        raise ValueError(f"FVD's I3D needs at least {MIN_FRAMES} frames, got {videos.shape[1]}")
    device = torch.device(device) if device is not None else videos.device
    model = get_i3d(cache_dir).to(device)
    bf16 = _use_bf16(precision, device)
    feats = []
    chunks = list(batch_slices(len(videos), batch_size))
    for sl in tqdm(chunks, desc="I3D features", disable=not progress, leave=False):
        x = preprocess(videos[sl].to(device))  # (B, 3, T, 224, 224) float32
        feats.append(model(x.to(torch.bfloat16) if bf16 else x).double().cpu())
    return torch.cat(feats) if feats else torch.zeros(0, 400, dtype=torch.float64)


def _f64(x: Array) -> torch.Tensor:
    return torch.as_tensor(x).detach().to("cpu", torch.float64)


@contextmanager
def _one_thread() -> Iterator[None]:
    """Run small dense linear algebra on one thread: on a few shared cores, multi-threaded
    LAPACK on a 400x400 matrix mostly spin-waits (seconds instead of ~20 ms)."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        yield
    finally:
        torch.set_num_threads(before)


def gaussian_stats(features: Array, ddof: int = 1) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean ``(D,)`` and covariance ``(D, D)`` (divisor ``N - ddof``) of ``(N, D)``, float64."""
    f = _f64(features)
    if f.dim() != 2 or len(f) <= ddof:
        raise ValueError(f"need features (N, D) with N > {ddof}, got shape {tuple(f.shape)}")
    if not torch.isfinite(f).all():
        raise ValueError("features contain NaN or inf")
    mu = f.mean(dim=0)
    centred = f - mu
    return mu, centred.T @ centred / (len(f) - ddof)


def _psd_sqrt(s: torch.Tensor) -> torch.Tensor:
    """Symmetric square root of a symmetric PSD matrix (negative round-off eigenvalues -> 0)."""
    vals, vecs = torch.linalg.eigh((s + s.T) / 2)
    return (vecs * vals.clamp(min=0).sqrt()) @ vecs.T


def frechet_distance(mu1: Array, sigma1: Array, mu2: Array, sigma2: Array) -> float:
    """Squared Fréchet (2-Wasserstein) distance between N(mu1, sigma1) and N(mu2, sigma2).

    ``tr((S1 S2)^1/2) = tr((S1^1/2 S2 S1^1/2)^1/2)``, computed in float64 from the eigenvalues
    of the symmetric PSD matrix ``S1^1/2 S2 S1^1/2``; the result is clipped at 0 (round-off).
    """
    mu1, sigma1, mu2, sigma2 = (_f64(a) for a in (mu1, sigma1, mu2, sigma2))
    d = mu1.shape[0] if mu1.dim() == 1 else -1
    if mu1.shape != mu2.shape or sigma1.shape != (d, d) or sigma2.shape != (d, d):
        raise ValueError(
            f"shapes disagree: mu {tuple(mu1.shape)} / {tuple(mu2.shape)}, "
            f"sigma {tuple(sigma1.shape)} / {tuple(sigma2.shape)}"
        )
    with _one_thread():
        root1 = _psd_sqrt(sigma1)
        middle = root1 @ sigma2 @ root1
        eig = torch.linalg.eigvalsh((middle + middle.T) / 2)
    trace_sqrt = eig.clamp(min=0).sqrt().sum()
    diff = mu1 - mu2
    d2 = diff @ diff + sigma1.trace() + sigma2.trace() - 2.0 * trace_sqrt
    return max(float(d2), 0.0)


def fvd(
    real: torch.Tensor,
    generated: torch.Tensor,
    context_frames: int = 0,
    include_context: bool = True,
    ddof: int = 1,
    batch_size: int = 8,
    precision: str = "fp32",
    device: str | torch.device | None = None,
    progress: bool = False,
    cache_dir: str | os.PathLike | None = None,
) -> float:
    """FVD between real ``(N_r, T, 3, H, W)`` and generated ``(N_g, T, 3, H, W)`` videos.

    Videos are uint8 [0, 255] or float [0, 1]. With ``include_context=False`` the first
    ``context_frames`` frames of both sets are dropped before the features (at least 9 must
    remain). N_r and N_g may differ (e.g. several samples per real clip); report both.
    """
    if real.dim() != 5 or generated.dim() != 5 or real.shape[1:] != generated.shape[1:]:
        raise ValueError(
            f"real and generated must be (N, T, 3, H, W) with equal T, H, W: "
            f"{tuple(real.shape)} vs {tuple(generated.shape)}"
        )
    if not 0 <= context_frames < real.shape[1]:
        raise ValueError(f"context_frames={context_frames} out of range for T={real.shape[1]}")
    if not include_context:
        real, generated = real[:, context_frames:], generated[:, context_frames:]
    kw = dict(batch_size=batch_size, precision=precision, device=device, cache_dir=cache_dir)
    f_real = i3d_features(real, progress=progress, **kw)
    f_gen = i3d_features(generated, progress=progress, **kw)
    return frechet_distance(*gaussian_stats(f_real, ddof), *gaussian_stats(f_gen, ddof))


def _as_unit_float(x: torch.Tensor, name: str) -> torch.Tensor:
    """uint8 [0, 255] -> float32 [0, 1]; float inputs are checked to lie in [0, 1]."""
    if x.dtype == torch.uint8:
        return x.float() / 255.0
    if not x.is_floating_point():
        raise TypeError(f"{name} must be uint8 or float, got {x.dtype}")
    x = x.float()
    if not torch.isfinite(x).all():
        raise ValueError(f"{name} contains NaN or inf")
    if x.numel() and (x.min() < -1e-3 or x.max() > 1 + 1e-3):
        raise ValueError(
            f"{name} has values in [{x.min():.3f}, {x.max():.3f}]; expected float in [0, 1] "
            "(or uint8 in [0, 255])"
        )
    return x
