"""Motion prompts of the SAMPO baseline: point trajectories over the context frames that condition
generation.

The conference model tracks points with a learned point tracker; none is available here (no
weights may be downloaded), so the trajectories come from classical dense optical flow (OpenCV
DIS or Farneback, :mod:`sampo.world.optical_flow`) chained over the context frames: points start
on a regular ``grid x grid`` lattice of the first context frame and each follows the flow,
``p_{j+1} = p_j + flow_j(p_j)`` (bilinear in the flow field). The ``points`` trajectories with the
longest paths are kept (the moving robot and objects; ties keep lattice order), and each becomes
one prompt token from ``FEATURES`` numbers: its end position (fractions of the frame), its mean
and its last velocity (sixteenths of the frame per step) and a flag that says whether the context
had two frames or more (a single frame carries no motion: velocities are zero).

Prompts are computed from frames decoded from the context latents, the same way at training and
at inference, and stay fixed over a rollout (they describe the observed history).
"""

from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn

from sampo.world.layers import MLP
from sampo.world.optical_flow import dense_flow

FEATURES = 7
_VELOCITY_UNIT = 16.0  # velocities are given in 1/16 of the frame per step


def _bilinear(field: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Sample ``field (H, W, 2)`` at pixel positions ``pts (N, 2)`` = (x, y), border-clamped."""
    h, w = field.shape[:2]
    x = np.clip(pts[:, 0] - 0.5, 0, w - 1)  # pixel centres at +0.5
    y = np.clip(pts[:, 1] - 0.5, 0, h - 1)
    x0, y0 = np.floor(x).astype(int), np.floor(y).astype(int)
    x1, y1 = np.minimum(x0 + 1, w - 1), np.minimum(y0 + 1, h - 1)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    top = field[y0, x0] * (1 - fx) + field[y0, x1] * fx
    bottom = field[y1, x0] * (1 - fx) + field[y1, x1] * fx
    return top * (1 - fy) + bottom * fy


def lattice(grid: int, height: int, width: int) -> np.ndarray:
    """Start points ``(grid^2, 2)``: centres of a ``grid x grid`` lattice, row-major, as (x, y)."""
    ys, xs = np.meshgrid(
        (np.arange(grid) + 0.5) * height / grid, (np.arange(grid) + 0.5) * width / grid,
        indexing="ij",
    )  # fmt: skip
    return np.stack([xs.ravel(), ys.ravel()], axis=1).astype(np.float32)


def trajectories(flows: np.ndarray, grid: int, height: int, width: int) -> np.ndarray:
    """Chain ``flows (T-1, H, W, 2)`` from the lattice: positions ``(grid^2, T, 2)`` in pixels."""
    p = lattice(grid, height, width)
    out = [p]
    for f in flows:
        p = p + _bilinear(f, p)
        out.append(p)
    return np.stack(out, axis=1)


def prompt_features(traj: np.ndarray, points: int, height: int, width: int) -> np.ndarray:
    """The ``points`` longest trajectories of ``traj (N, T, 2)`` as ``(points, FEATURES)``."""
    steps = np.diff(traj, axis=1)  # (N, T-1, 2)
    path = np.linalg.norm(steps, axis=-1).sum(1) if steps.shape[1] else np.zeros(len(traj))
    keep = np.argsort(-path, kind="stable")[:points]
    size = np.array([width, height], dtype=np.float32)
    end = traj[keep, -1] / size
    if steps.shape[1]:
        mean_v = steps[keep].mean(1) / size * _VELOCITY_UNIT
        last_v = steps[keep, -1] / size * _VELOCITY_UNIT
        valid = np.ones((len(keep), 1), np.float32)
    else:
        mean_v = last_v = np.zeros((len(keep), 2), np.float32)
        valid = np.zeros((len(keep), 1), np.float32)
    return np.concatenate([end, mean_v, last_v, valid], axis=1).astype(np.float32)


def episode_flows(gray: np.ndarray, method: str = "dis") -> np.ndarray:
    """The flow between each pair of consecutive grey frames ``(T, H, W)``: ``(T-1, H, W, 2)``."""
    if len(gray) < 2:
        return np.zeros((0, *gray.shape[1:], 2), np.float32)
    return np.stack([dense_flow(a, b, method) for a, b in zip(gray[:-1], gray[1:])])


def motion_prompts(gray: np.ndarray, points: int, grid: int, method: str = "dis") -> torch.Tensor:
    """Prompts of a batch of contexts, grey frames ``(B, T, H, W)`` uint8 -> ``(B, points,
    FEATURES)`` float32."""
    if gray.ndim != 4:
        raise ValueError(f"motion prompts need grey frames (B, T, H, W), got {gray.shape}")
    h, w = gray.shape[-2:]
    feats = [
        prompt_features(trajectories(episode_flows(g, method), grid, h, w), points, h, w)
        for g in gray
    ]
    return torch.from_numpy(np.stack(feats))


class MotionPromptEncoder(nn.Module):
    """Prompt features ``(B, P, FEATURES)`` -> prompt tokens ``(B, P, d)``."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.mlp = MLP(FEATURES, dim, dim)
        self.emb = nn.Parameter(torch.randn(dim) * 0.02)

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        return self.mlp(feats) + self.emb
