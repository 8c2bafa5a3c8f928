"""Pool_s of equation (7): spatial pooling of a latent scale followed by a projection to D.

One operator serves three places: the target of the planning loss L_plan (eq. 8), the validity
mask of the counterfactual loss on pooled latent motion delta_z (eq. 16), and the world-model
metrics (AA_cos, eq. 29). The pooling is an area average to a ``k x k`` grid
(``k = min(pool_side, H_s)``); the projection is a *fixed* matrix with orthonormal columns, so
``||Pool_s(a) - Pool_s(b)||_2`` equals the distance of the pooled grids and cosines are kept: the
metrics do not depend on a random initialisation, and the stop-gradient target of L_plan cannot
collapse.
"""

from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F


def _orthonormal_columns(rows: int, cols: int, seed: int) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    q, r = torch.linalg.qr(torch.randn(rows, cols, generator=g, dtype=torch.float64))
    q = q * torch.sign(torch.diagonal(r)).unsqueeze(0)  # unique, deterministic
    return q.float()  # (rows, cols), q^T q = I


class LatentPool(nn.Module):
    """``Pool_s``: ``(..., C, H_s, W_s) -> (..., D)`` for every scale s."""

    def __init__(self, scales: list[int], channels: int, dim: int, pool_side: int) -> None:
        super().__init__()
        self.sides = [min(pool_side, side) for side in scales]
        self.dim = dim
        for s, k in enumerate(self.sides):
            feats = channels * k * k
            if feats > dim:
                raise ValueError(f"Pool_{s}: {feats} pooled features exceed D={dim}")
            self.register_buffer(f"proj_{s}", _orthonormal_columns(dim, feats, seed=1000 + s))

    def pooled_grid(self, z: torch.Tensor, scale: int) -> torch.Tensor:
        """Area pooling only: ``(..., C, H, W) -> (..., C * k * k)``."""
        lead = z.shape[:-3]
        k = self.sides[scale]
        g = F.adaptive_avg_pool2d(z.reshape(-1, *z.shape[-3:]).float(), (k, k))
        return g.reshape(*lead, -1)

    def forward(self, z: torch.Tensor, scale: int) -> torch.Tensor:
        """Equation (7): ``z~ = Pool_s(z^s)``, ``(..., C, H_s, W_s) -> (..., D)``."""
        proj = getattr(self, f"proj_{scale}")  # (D, C k k)
        return self.pooled_grid(z, scale) @ proj.t()
