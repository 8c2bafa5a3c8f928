"""World-model-native metrics of paper section IV-D (equations 29-33) and the per-scale action
energy E_s(a) of section III-D, as formulas on latent tensors.

Everything here is computed in the latent space of the model, before RGB decoding. Pyramids are
lists ``[z^1 .. z^S]`` (coarsest first) of tensors ``(..., C, H_s, W_s)`` with the same leading
shape. The model queries that produce the tensors live in :mod:`sampo.evaluation.probes`.

Conventions (also written into every report):

- **distance** ``d`` of eq. (30) and the drift of eq. (33): :func:`pyramid_rms`, the root mean
  square over *every element of the whole pyramid*, ``sqrt(sum_s ||a^s - b^s||^2 / sum_s n_s)``
  (``n_s = C H_s W_s``). It is ``||.||_2`` of the paper divided by ``sqrt(sum_s n_s)``, so numbers
  do not grow with the latent size. Latents are normalised per channel by the tokenizer (unit
  variance), so 0 is perfect and an unrelated frame of the data gives about ``sqrt(2)``.
- **AA_cos** (eq. 29): per scale the cosine between ``Pool_s(z^_{t+1}) - Pool_s(z_t)`` and
  ``Pool_s(z_{t+1}) - Pool_s(z_t)`` with the model's shared ``Pool_s`` (eq. 7); only
  (step, scale) pairs whose true pooled motion ``||Delta z*||_2`` exceeds ``min_motion`` count
  (the same quantity as delta_z of eq. 16); the mean is over those pairs, per scale over its own.
- **CF Acc** (eq. 31): ``100 * mean(1[D+ < D-] + 1/2 1[D+ = D-])``. Ties count one half, so a
  model that ignores the action (``D+ == D-`` exactly) scores 50 %; values within a relative
  ``tie_rtol`` are ties (floating-point round-off, never a real preference).
- **No-op Res.** (eq. 32): ``100 * RMS(Delta v_ctrl^s) / (RMS(v_drift^s) + eps)`` per no-op step,
  scale and flow time, averaged (RMS = L2 / sqrt(n_s): the ratio is the paper's, ``eps`` is per
  element). The evaluation takes ``Delta v_ctrl = v(., a) - v(., a_∅)`` of the whole network and
  ``v_drift = v(., a_∅)`` (:func:`sampo.evaluation.probes.control_split`), on near-null steps
  whose action is not exactly a_∅.
- **E_s(a)**: ``RMS(v^s(., a) - v^s(., a_∅))``, per scale (per-element, so scales compare).

The action gain (ours, not the paper's) is in :mod:`sampo.metrics.gain`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.nn.functional as F

NOOP_EPS = 1e-6  # eps of eq. (32), per element
TIE_RTOL = 1e-6  # |D+ - D-| <= TIE_RTOL * (D+ + D-) is a tie in CF Acc


def _check_pyramids(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> None:
    if len(a) != len(b) or not a:
        raise ValueError(f"pyramids differ in scale count: {len(a)} vs {len(b)}")
    for s, (x, y) in enumerate(zip(a, b)):
        if x.shape != y.shape:
            raise ValueError(f"scale {s}: shapes differ, {tuple(x.shape)} vs {tuple(y.shape)}")


def pyramid_rms(a: Sequence[torch.Tensor], b: Sequence[torch.Tensor]) -> torch.Tensor:
    """RMS distance over the whole pyramid: ``[(..., C, H_s, W_s)] x 2 -> (...)`` float64."""
    _check_pyramids(a, b)
    sq = sum((x.double() - y.double()).pow(2).flatten(-3).sum(-1) for x, y in zip(a, b))
    n = sum(x.shape[-3] * x.shape[-2] * x.shape[-1] for x in a)
    return (sq / n).sqrt()


def rms(x: torch.Tensor) -> torch.Tensor:
    """Per-map root mean square: ``(..., C, H, W) -> (...)`` float64."""
    return x.double().pow(2).flatten(-3).mean(-1).sqrt()


# ---------------------------------------------------------------------------------- AA_cos


@dataclass
class Alignment:
    """A mean over valid (step, scale) pairs and per scale (None: no pair); equation (29) for
    AA_cos, and the same layout for the action gain of :mod:`sampo.metrics.gain`."""

    mean: float | None
    per_scale: list[float | None]
    pairs: int  # valid (step, scale) pairs
    per_scale_pairs: list[int]

    @classmethod
    def of(cls, values: Sequence[torch.Tensor]) -> Alignment:
        """From the values of the valid pairs of each scale ``[(n_s,)]``."""
        flat = torch.cat(list(values))
        return cls(
            float(flat.mean()) if len(flat) else None,
            [float(v.mean()) if len(v) else None for v in values],
            len(flat),
            [len(v) for v in values],
        )


def pooled_motion(
    pool,
    current: Sequence[torch.Tensor],
    predicted: Sequence[torch.Tensor],
    target: Sequence[torch.Tensor],
) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Per scale the predicted and the true pooled motion ``(Pool_s(z^_{t+1}) - Pool_s(z_t),
    Pool_s(z_{t+1}) - Pool_s(z_t))``, each ``(N, D)`` float64 (``pool(z, s)``: Pool_s of eq. 7)."""
    _check_pyramids(current, predicted)
    _check_pyramids(current, target)
    out = []
    for s in range(len(current)):
        z_t = pool(current[s].float(), s)  # (N, D)
        d_pred = pool(predicted[s].float(), s) - z_t
        d_true = pool(target[s].float(), s) - z_t
        out.append((d_pred.double(), d_true.double()))
    return out


def action_alignment(
    pool,
    current: Sequence[torch.Tensor],
    predicted: Sequence[torch.Tensor],
    target: Sequence[torch.Tensor],
    min_motion: float,
) -> Alignment:
    """AA_cos of equation (29).

    ``current`` z_t, ``predicted`` z^_{t+1}(a_t), ``target`` z_{t+1}: pyramids ``[(N, C, H_s,
    W_s)]`` (N steps). ``pool(z, s)`` is Pool_s of eq. (7) (``WorldModel.pool``). A predicted
    displacement of zero has cosine 0.
    """
    cos = []
    for d_pred, d_true in pooled_motion(pool, current, predicted, target):
        valid = d_true.norm(dim=-1) > min_motion  # (N,)
        cos.append(F.cosine_similarity(d_pred, d_true, dim=-1, eps=1e-12)[valid])
    return Alignment.of(cos)


# ---------------------------------------------------------------------------------- CF Acc


def counterfactual_accuracy(
    d_factual: torch.Tensor, d_counterfactual: torch.Tensor, tie_rtol: float = TIE_RTOL
) -> float | None:
    """CF Acc of equation (31) in percent from ``D+ (N,)`` and ``D- (N,)`` of eq. (30); ties
    count 1/2 (None when N = 0)."""
    if d_factual.shape != d_counterfactual.shape or d_factual.dim() != 1:
        raise ValueError(
            f"D+ and D- must be (N,) alike, got {tuple(d_factual.shape)} and "
            f"{tuple(d_counterfactual.shape)}"
        )
    if len(d_factual) == 0:
        return None
    p, n = d_factual.double(), d_counterfactual.double()
    tie = (p - n).abs() <= tie_rtol * (p + n)
    score = torch.where(tie, 0.5, (p < n).double())
    return float(100.0 * score.mean())


# ---------------------------------------------------------------------------------- No-op Res


def noop_residual(
    control: torch.Tensor, drift: torch.Tensor, eps: float = NOOP_EPS
) -> torch.Tensor:
    """The ratio inside equation (32), in percent: ``(..., C, H, W) x 2 -> (...)``."""
    if control.shape != drift.shape:
        raise ValueError(f"control {tuple(control.shape)} and drift {tuple(drift.shape)} differ")
    return 100.0 * rms(control) / (rms(drift) + eps)


# ---------------------------------------------------------------------------------- Drift


def drift_curve(predicted: Sequence[torch.Tensor], target: Sequence[torch.Tensor]) -> torch.Tensor:
    """Equation (33) before the average over k: the mean over clips of the pyramid RMS deviation
    at each rollout step, ``[(B, K, C, H_s, W_s)] x 2 -> (K,)`` float64."""
    _check_pyramids(predicted, target)
    if predicted[0].dim() != 5:
        raise ValueError(f"expected rollouts (B, K, C, H, W), got {tuple(predicted[0].shape)}")
    return pyramid_rms(predicted, target).mean(0)


def drift(curve: torch.Tensor) -> float:
    """Drift_K of equation (33): the mean of the curve over the K rollout steps."""
    if curve.numel() == 0:
        raise ValueError("drift of an empty curve")
    return float(curve.double().mean())


# ---------------------------------------------------------------------------------- E_s(a)


def action_energy(v_action: torch.Tensor, v_null: torch.Tensor) -> torch.Tensor:
    """E_s(a) of section III-D for one scale: ``RMS(v^s(., a) - v^s(., a_∅))``, ``(..., C, H, W)
    x 2 -> (...)``; both velocities at the same x_tau, tau, context and planner state."""
    if v_action.shape != v_null.shape:
        raise ValueError(f"velocities differ in shape: {v_action.shape} vs {v_null.shape}")
    return rms(v_action.double() - v_null.double())
