"""Optional optical-flow rectification at inference (paper section III-E), for both models.

An inference-time guidance baseline, off by default (``model.rectification=false``), which the
paper keeps as a diagnostic rather than as its long-horizon mechanism. Before generating
z_{t+1}, a motion prior is estimated from the last two frames of the history: their finest
latents are decoded, and the dense optical flow from frame t back to frame t-1 (OpenCV, see
:mod:`sampo.world.optical_flow`) is read under constant velocity as the motion from t to t+1. The
*warped previous latent* ``w^s = warp(z_t^s, flow)`` (per scale, the flow averaged onto its grid)
is then what sampling is steered toward:

- SAMPO++ (flow matching): with ``lambda = rectification_strength`` in [0, 1] the velocity of
  eq. (11) becomes ``v' = (1 - lambda) v + lambda v*``, where ``v* = (w - x_tau) / (1 - tau)`` is
  the straight-line velocity that takes ``x_tau`` to ``w`` (eq. 10's target with ``w`` as the data
  end point): ``lambda = 1`` lands on ``w``, ``lambda = 0`` is the model's own field. At ``tau =
  1`` (Heun's last corrector) no such velocity exists and ``v`` is kept.
- SAMPO (next-scale tokens): with ``lambda >= 0`` the logits of scale k gain
  ``-lambda ||r_k - e_j||^2`` for every code j, where ``r_k`` is the residual of ``w`` at that
  scale given the scales already generated (in normalised latent units): the model's distribution
  times a Gaussian likelihood of the warped latent.

With rectification off, rollouts never call into this module: sampling is unchanged bit for bit.
The first generated step of a rollout from a single context frame has no motion estimate and
is not rectified. Decoding needs a tokenizer: the one passed to the rollout, else the one
attached to the model (``attach_tokenizer``; ``from_pretrained`` attaches the bundled one).
"""

from __future__ import annotations

from pathlib import Path

import torch

from sampo.world.optical_flow import batch_flow, flow_to_grid, to_gray, warp

_ATTACHED = "_sampo_frame_tokenizer"


def attach_tokenizer(model: torch.nn.Module, tokenizer) -> None:
    """Let ``model`` decode latents to frames when no tokenizer is passed to it (motion prompts,
    rectification): ``tokenizer`` is a tokenizer or the directory of one (loaded on first use).
    It is not a submodule: its weights stay out of the model's state."""
    object.__setattr__(model, _ATTACHED, tokenizer)


def frame_tokenizer(model: torch.nn.Module, tokenizer=None):
    """The tokenizer to decode with: ``tokenizer`` if given, else the attached one, else None."""
    if tokenizer is not None:
        return tokenizer
    tok = getattr(model, _ATTACHED, None)
    if isinstance(tok, (str, Path)):
        from sampo.tokenizer.autoencoder import Tokenizer

        tok = Tokenizer.from_pretrained(tok)
        attach_tokenizer(model, tok)
    return tok


def decode_frames(tokenizer, f0: torch.Tensor) -> torch.Tensor:
    """Normalised base latents ``(N, C, h, w)`` -> frames ``(N, 3, H, W)`` in [0, 1] (CPU)."""
    with torch.no_grad():
        return torch.as_tensor(tokenizer.decode(f0.float())).float().cpu()


@torch.no_grad()
def warped_targets(
    prev: list[torch.Tensor],  # [(N, C, s, s)] z_{t-1}
    cur: list[torch.Tensor],  # [(N, C, s, s)] z_t
    tokenizer,
    method: str = "dis",
) -> list[torch.Tensor]:
    """The warped previous latent ``w^s`` for z_{t+1}^s, every scale: ``[(N, C, s, s)]``."""
    if tokenizer is None:
        raise ValueError(
            "rectification needs frames for its optical flow: pass tokenizer= to the rollout or "
            "attach one (sampo.world.rectification.attach_tokenizer)"
        )
    n = cur[0].shape[0]
    frames = decode_frames(tokenizer, torch.cat([prev[-1], cur[-1]]))
    gray = to_gray(frames)
    back = torch.from_numpy(batch_flow(gray[n:], gray[:n], method))  # t -> t-1: (N, H, W, 2)
    out = []
    for z in cur:
        offset = flow_to_grid(back, z.shape[-1])
        out.append(warp(z, offset).to(z.device))
    return out


def rectify_velocity(
    v: torch.Tensor, x: torch.Tensor, tau: torch.Tensor, target: torch.Tensor, strength: float
) -> torch.Tensor:
    """``v' = (1 - lambda) v + lambda (target - x) / (1 - tau)`` per sample (``tau (B,)``);
    samples at ``tau = 1`` keep ``v``."""
    t = tau.float().view(-1, *([1] * (x.dim() - 1)))
    gap = 1.0 - t
    open_ = gap > 1e-6
    straight = (target.float() - x.float()) / gap.clamp_min(1e-6)
    steered = (1.0 - strength) * v.float() + strength * straight
    return torch.where(open_, steered, v.float())


def rectify_logits(
    logits: torch.Tensor,  # (N, L, V)
    residual: torch.Tensor,  # (N, L, C): r_k per token, normalised units
    codebook: torch.Tensor,  # (V, C): codes, the same units
    strength: float,
) -> torch.Tensor:
    """``logits - lambda ||r - e_j||^2`` (the SAMPO form above)."""
    d = (
        residual.float().pow(2).sum(-1, keepdim=True)
        - 2 * residual.float() @ codebook.float().t()
        + codebook.float().pow(2).sum(-1)
    )
    return logits.float() - strength * d
