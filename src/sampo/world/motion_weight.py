"""Motion-weighted flow loss (ours; the paper has no such term, off by default).

On small-object scenes such as PushT almost every latent cell is static from one frame to the
next: the agent covers a fraction of one 8x8 cell and the T block a few. Under the plain flow
matching loss (eq. 12) those cells weigh as much as the background, so a short run learns to
copy the scene long before it learns to move what the action moves. ``flow_motion_weight``
(beta) re-weights the per-element squared velocity error of L_Flow by the size of the true
change of each cell,

    w_c = (1 + beta * m_c / mean(m)) / (1 + beta),   m_c = ||z_{t+1}^s(c) - z_t^s(c)||_2,

the norm over channels and the mean over all cells of the batch at that scale, so the weights
average one and beta = 0 gives eq. (12) unchanged. Only L_Flow is weighted; the counterfactual
and no-op terms keep their own per-sample errors.
"""

from __future__ import annotations

import torch


def motion_weights(
    next_latent: torch.Tensor, last_latent: torch.Tensor, beta: float
) -> torch.Tensor:
    """``(M, C, H, W)`` pair -> ``(M, 1, H, W)`` weights with mean one over the batch."""
    if next_latent.shape != last_latent.shape:
        raise ValueError(
            f"motion_weights: next and last latents differ in shape, "
            f"{tuple(next_latent.shape)} vs {tuple(last_latent.shape)}"
        )
    m = (next_latent.float() - last_latent.float()).pow(2).sum(1, keepdim=True).sqrt()
    w = 1.0 + beta * m / m.mean().clamp_min(1e-8)
    return w / (1.0 + beta)


def weighted_mse(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor) -> torch.Tensor:
    """Per-sample weighted mean squared error ``(M,)``; ``weight`` broadcasts over channels."""
    err = (pred.float() - target.float()).pow(2) * weight
    return err.flatten(1).mean(1)
