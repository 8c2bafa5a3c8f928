"""Classical dense optical flow on frames, and warping latent maps by it.

Shared by the SAMPO baseline's motion prompts (:mod:`sampo.world.sampo.motion`) and the optional
optical-flow rectification of both models (paper section III-E, :mod:`sampo.world.rectification`).
The flow is OpenCV's DIS (dense inverse search, ``method="dis"``) or Farneback's polynomial
expansion (``"farneback"``) on grey-level frames: no learned network, no weights to download.

Convention: ``dense_flow(a, b)[y, x] = (dx, dy)`` in pixels, such that ``b(x + dx, y + dy)``
matches ``a(x, y)``: where the content of ``a`` moved to in ``b``.
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

METHODS = ("dis", "farneback")


def _cv2():
    try:
        import cv2
    except ImportError as exc:  # pragma: no cover - a dependency of the package
        raise ImportError("optical flow needs OpenCV: pip install opencv-python-headless") from exc
    return cv2


def to_gray(frames: np.ndarray | torch.Tensor) -> np.ndarray:
    """Frames ``(..., H, W, 3)`` uint8 (as stored) or a float tensor ``(..., 3, H, W)`` in [0, 1]
    (as decoded) -> grey ``(..., H, W)`` uint8."""
    if isinstance(frames, torch.Tensor) and frames.is_floating_point():
        arr = (frames.detach().float().clamp(0, 1) * 255.0).movedim(-3, -1).cpu().numpy()
    elif isinstance(frames, torch.Tensor):
        arr = frames.detach().cpu().numpy().astype(np.float32)
    else:
        arr = np.asarray(frames, dtype=np.float32)
    if arr.shape[-1] != 3:
        raise ValueError(f"frames must be (..., H, W, 3) or (..., 3, H, W), got {arr.shape}")
    gray = arr @ np.array([0.299, 0.587, 0.114], dtype=np.float32)
    return np.clip(gray + 0.5, 0, 255).astype(np.uint8)


def dense_flow(a: np.ndarray, b: np.ndarray, method: str = "dis") -> np.ndarray:
    """Flow from grey frame ``a (H, W)`` to ``b (H, W)`` (uint8): ``(H, W, 2)`` float32 pixels."""
    cv2 = _cv2()
    if method not in METHODS:
        raise ValueError(f"optical flow method must be one of {'|'.join(METHODS)}, got {method!r}")
    a, b = np.ascontiguousarray(a), np.ascontiguousarray(b)
    if method == "dis":
        dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_MEDIUM)
        dis.setPatchSize(min(8, max(4, min(a.shape) // 8)))
        dis.setPatchStride(max(1, dis.getPatchSize() // 2))
        flow = dis.calc(a, b, None)
    else:
        flow = cv2.calcOpticalFlowFarneback(a, b, None, 0.5, 3, 9, 3, 5, 1.1, 0)
    return np.asarray(flow, dtype=np.float32)


def batch_flow(a: np.ndarray, b: np.ndarray, method: str = "dis") -> np.ndarray:
    """:func:`dense_flow` over a batch of grey frames ``(N, H, W)`` -> ``(N, H, W, 2)``."""
    if a.shape != b.shape or a.ndim != 3:
        raise ValueError(f"flow needs two (N, H, W) batches alike, got {a.shape} and {b.shape}")
    return (
        np.stack([dense_flow(x, y, method) for x, y in zip(a, b)])
        if len(a)
        else np.zeros((0, *a.shape[1:], 2), np.float32)
    )


def flow_to_grid(flow: torch.Tensor, side: int) -> torch.Tensor:
    """Pixel flow ``(N, H, W, 2)`` -> the same motion on a ``side x side`` latent grid, in cells:
    area-averaged and scaled by ``side / W`` (resp. ``side / H``): ``(N, side, side, 2)``."""
    n, h, w, _ = flow.shape
    f = F.adaptive_avg_pool2d(flow.permute(0, 3, 1, 2).float(), (side, side))
    scale = torch.tensor([side / w, side / h], dtype=f.dtype, device=f.device).view(1, 2, 1, 1)
    return (f * scale).permute(0, 2, 3, 1)


def warp(z: torch.Tensor, offset: torch.Tensor) -> torch.Tensor:
    """Backward warp: ``out[y, x] = z[y + dy, x + dx]`` (bilinear, border-clamped) for latent
    maps ``z (N, C, s, s)`` and cell offsets ``offset (N, s, s, 2)`` = (dx, dy)."""
    n, _, h, w = z.shape
    ys, xs = torch.meshgrid(
        torch.arange(h, dtype=torch.float32, device=z.device),
        torch.arange(w, dtype=torch.float32, device=z.device),
        indexing="ij",
    )
    x = xs.unsqueeze(0) + offset[..., 0].to(z.device, torch.float32)
    y = ys.unsqueeze(0) + offset[..., 1].to(z.device, torch.float32)
    grid = torch.stack([(2 * x + 1) / w - 1, (2 * y + 1) / h - 1], dim=-1)  # align_corners=False
    return F.grid_sample(
        z.float(), grid, mode="bilinear", padding_mode="border", align_corners=False
    )
