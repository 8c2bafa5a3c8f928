"""Fourier features of the action and absolute grid positions for the renderer (ours; both off
by default, the paper's network is unchanged then).

Why: the ACVF control atom of equation (14) is ``W_o(RMSNorm(u) ⊙ B_s psi(ā))``: a product of
the token features ``u`` and one action vector shared by every token. PC-RoPE (eq. 19-21) puts
position into attention only, so ``u`` carries no absolute position of its own, and the atom can
only localise an effect through what the token shows. Where the action names a place in the
frame (an absolute target point, such as gym-pusht's raw command, kept as ``actions_raw`` in
sampo's PushT store), the model must put the effect *at* that place. Two options give the
product what it needs (sampo's PushT store itself uses the relative command ``dx, dy``, a
displacement from the agent, for which attention's relative positions already suffice):

- ``action_fourier = K``: ``psi`` reads ``[ā, sin(omega_k ā), cos(omega_k ā) - 1]`` for
  ``omega_k = pi 2^(k-1)``, k = 0..K-1 (periods 4, 2, 1, 0.5 ... in standardised action units),
  so ``psi`` can express narrow functions of the action. Every feature is zero at ``ā = 0``, so
  ``psi(0) = 0`` and the no-op guarantee of eq. (13) holds exactly.
- ``renderer_abs_pos = true``: each token's context gets a learned projection of sinusoidal
  features of its resolution-normalised cell centre (eq. 19's ``p``, the same for every scale),
  so the product ``u ⊙ B_s psi(ā)`` can form terms like ``cos(omega (p - ā))``: an effect placed
  where the action points. The projection starts at zero (the network starts as the paper's).

The features are action-free on the position side, so the drift ``v(.., a_null)`` stays
action-free.
"""

from __future__ import annotations

import math

import torch
import torch.nn as nn


def octave_angles(x: torch.Tensor, octaves: int) -> torch.Tensor:
    """``(..., D) -> (..., D * octaves)``: ``omega_k x``, ``omega_k = pi 2^(k-1)``, k < K."""
    omega = math.pi * 2.0 ** (torch.arange(octaves, device=x.device, dtype=x.dtype) - 1)
    return (x.unsqueeze(-1) * omega).flatten(-2)


def fourier_action(a: torch.Tensor, octaves: int) -> torch.Tensor:
    """``(B, A) -> (B, A (1 + 2 octaves))``: ``[ā, sin(omega_k ā), cos(omega_k ā) - 1]``,
    zero where ``ā = 0``."""
    if octaves <= 0:
        return a
    x = octave_angles(a, octaves)
    feats = [a, torch.sin(x), torch.cos(x) - 1]
    return torch.cat(feats, dim=-1)


def fourier_width(action_dim: int, octaves: int) -> int:
    return action_dim * (1 + 2 * max(octaves, 0))


def cell_centres(side: int) -> torch.Tensor:
    """Resolution-normalised cell centres ``(side * side, 2)`` in ``[-1, 1]``, row-major."""
    c = (torch.arange(side, dtype=torch.float32) + 0.5) / side * 2 - 1
    hh, ww = torch.meshgrid(c, c, indexing="ij")
    return torch.stack([hh.reshape(-1), ww.reshape(-1)], dim=-1)


class GridPosition(nn.Module):
    """Learned projection of sinusoidal features of each token's cell centre (``renderer_abs_pos``),
    zero at initialisation."""

    def __init__(self, dim: int, sides: list[int]) -> None:
        super().__init__()
        self.octaves = max(1, int(math.log2(max(sides))) + 1)
        self.proj = nn.Linear(4 * self.octaves, dim, bias=False)
        nn.init.zeros_(self.proj.weight)
        angles = [octave_angles(cell_centres(side), self.octaves) for side in sides]  # (N, 2K)
        # per scale: (H_s W_s, 4K); fixed, not saved
        self._feats = [torch.cat([torch.sin(x), torch.cos(x)], dim=-1) for x in angles]

    def forward(self, scale_ids: list[int], device: torch.device, dtype: torch.dtype):
        """``(N, dim)`` for the tokens of ``scale_ids`` in order."""
        f = torch.cat([self._feats[s] for s in scale_ids]).to(device=device, dtype=dtype)
        return self.proj(f)
