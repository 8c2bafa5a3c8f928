"""Action gain: how far the model moves what reality moves (ours; the paper has no such metric).

AA_cos (eq. 29) measures the direction of the predicted motion only: a model that moves the
scene a tenth as far as reality, in the right direction, has AA_cos 1. The gain measures the
amount, as the projection of the predicted motion on the true motion, per step:

    gain = <d_hat, d> / ||d||^2

1 = moves as far as reality (along it), 0 = does not move (or moves only across it), 0.5 = half
as far, negative = backwards. It is averaged over the steps with real motion, ``||d|| >
min_motion`` (the same steps as AA_cos, so the two read side by side).

- :func:`action_gain`: in latent space, on the pooled motion of AA_cos (``Pool_s(z^_{t+1}) -
  Pool_s(z_t)`` against ``Pool_s(z_{t+1}) - Pool_s(z_t)``), per scale and over every valid
  (step, scale) pair;
- :func:`displacement_gain`: on positions, e.g. the PushT agent's and T block's centres found on
  decoded frames (``sampo.evaluation.gains``); pairs with a position not found (NaN) are left
  out.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch

from sampo.metrics.world import Alignment, pooled_motion


def projection_gain(d_pred: torch.Tensor, d_true: torch.Tensor) -> torch.Tensor:
    """``<d_hat, d> / ||d||^2`` per row: ``(N, D) x 2 -> (N,)`` float64 (inf / nan where d = 0:
    select rows with real motion first)."""
    if d_pred.shape != d_true.shape:
        raise ValueError(f"motions differ in shape: {tuple(d_pred.shape)} vs {tuple(d_true.shape)}")
    p, t = d_pred.double(), d_true.double()
    return (p * t).sum(-1) / t.pow(2).sum(-1)


def action_gain(
    pool,
    current: Sequence[torch.Tensor],
    predicted: Sequence[torch.Tensor],
    target: Sequence[torch.Tensor],
    min_motion: float,
) -> Alignment:
    """The action gain per scale and overall, on the pooled motion of AA_cos: ``current`` z_t,
    ``predicted`` z^_{t+1}(a_t), ``target`` z_{t+1} as pyramids ``[(N, C, H_s, W_s)]``; a (step,
    scale) pair counts when ``||Pool_s(z_{t+1}) - Pool_s(z_t)||_2 > min_motion``."""
    gains = []
    for d_pred, d_true in pooled_motion(pool, current, predicted, target):
        valid = d_true.norm(dim=-1) > min_motion
        gains.append(projection_gain(d_pred[valid], d_true[valid]))
    return Alignment.of(gains)


@dataclass
class DisplacementGain:
    mean: float | None  # None: no valid pair
    pairs: int  # pairs with real motion and both positions found


def displacement_gain(
    start: torch.Tensor,
    predicted: torch.Tensor,
    true: torch.Tensor,
    min_displacement: float,
    predicted_start: torch.Tensor | None = None,
) -> DisplacementGain:
    """The gain of a position ``(N, D)``: ``predicted - predicted_start`` projected on ``true -
    start`` over the pairs with ``||true - start|| > min_displacement`` and no NaN.
    ``predicted_start`` (default ``start``) is where the prediction starts as seen by the same
    finder, so that a constant offset of the finder on predicted frames cancels."""
    ref = start if predicted_start is None else predicted_start
    for name, x in (("predicted", predicted), ("true", true), ("predicted_start", ref)):
        if x.shape != start.shape or x.dim() != 2:
            raise ValueError(f"{name} positions must be (N, D) like start {tuple(start.shape)}")
    d_pred, d_true = (predicted - ref).double(), (true - start).double()
    found = torch.isfinite(d_pred).all(-1) & torch.isfinite(d_true).all(-1)
    valid = found & (d_true.nan_to_num(0.0).norm(dim=-1) > min_displacement)
    g = projection_gain(d_pred[valid], d_true[valid])
    return DisplacementGain(float(g.mean()) if len(g) else None, len(g))
