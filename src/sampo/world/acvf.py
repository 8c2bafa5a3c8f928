"""The Action-Controlled Velocity Field of paper section III-D (equations 13-15, Algorithm 1).

``v = v_drift(u; c) + eta_s * m ⊙ (g ⊙ Phi_s(u, ā))`` with

- ``Phi_s(u, ā) = W_o(RMSNorm(u) ⊙ B_s psi(ā))`` (eq. 14): ``psi`` is a bias-free MLP whose
  activation vanishes at 0, so ``psi(0) = 0`` exactly; ``B_s`` is a small random scale-specific
  basis; ``W_o`` has no bias;
- ``g = gamma_max tanh(W_g h^s)`` (eq. 15), so ``|g| <= gamma_max``;
- ``m = sigmoid(MLP([RMSNorm(u), h^s]))`` (eq. 15), one value per token (a spatial mask);
- ``eta_s`` a learnable scalar per scale, initialised at zero (used as ``eta_scale * eta``: a
  larger effective learning rate for the gate under Adam).

Hence the control residual is exactly zero for the no-op ``ā = 0`` (at any time in training)
and for every action at initialisation. This module computes the residual only; the passive
branch is the renderer block or velocity head it is attached to.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn as nn
import torch.nn.functional as F

from sampo.world.action_features import fourier_action, fourier_width
from sampo.world.layers import RMSNorm


class ActionEncoder(nn.Module):
    """``psi``: centred action ``ā (B, A) -> (B, E)`` with ``psi(0) = 0`` (no biases, SiLU).
    ``fourier > 0`` first maps ``ā`` to its Fourier features (ours; zero at ``ā = 0``,
    :mod:`sampo.world.action_features`); ``scale`` (ours, 1 = off) multiplies ``ā`` first."""

    def __init__(self, action_dim: int, dim: int, fourier: int = 0, scale: float = 1.0) -> None:
        super().__init__()
        self.fourier, self.scale = fourier, float(scale)
        self.fc1 = nn.Linear(fourier_width(action_dim, fourier), dim, bias=False)
        self.fc2 = nn.Linear(dim, dim, bias=False)

    def forward(self, a: torch.Tensor) -> torch.Tensor:
        if self.scale != 1.0:
            a = a * self.scale
        return self.fc2(F.silu(self.fc1(fourier_action(a, self.fourier))))


@dataclass
class ControlOut:
    residual: torch.Tensor  # (B, N, out): Delta v_ctrl (or the hidden-feature residual)
    gain: torch.Tensor  # (B, n, out): g per scale segment
    mask: torch.Tensor  # (B, N, 1): m per token


def per_token(x: torch.Tensor, seg: torch.Tensor | None) -> torch.Tensor:
    """Spread per-segment values ``(B, n, ...)`` to tokens ``(B, N, ...)`` (``seg``: (N,))."""
    return x if seg is None else x[:, seg]


class ACVF(nn.Module):
    """Action-control residual ``eta_s m ⊙ (g ⊙ Phi_s(u, ā))`` of equation (13)."""

    def __init__(
        self,
        dim: int,
        out_dim: int,
        state_dim: int,
        action_embed_dim: int,
        num_scales: int,
        gamma_max: float,
        basis_init: float,
        mask_hidden: int,
        eta_scale: float = 1.0,
    ) -> None:
        super().__init__()
        self.gamma_max = gamma_max
        self.eta_scale = eta_scale
        self.norm = RMSNorm(dim)
        self.basis = nn.Parameter(torch.randn(num_scales, dim, action_embed_dim) * basis_init)
        self.w_o = nn.Linear(dim, out_dim, bias=False)
        self.w_g = nn.Linear(state_dim, out_dim)
        self.mask_u = nn.Linear(dim, mask_hidden)
        self.mask_h = nn.Linear(state_dim, mask_hidden, bias=False)
        self.mask_out = nn.Linear(mask_hidden, 1)
        self.eta = nn.Parameter(torch.zeros(num_scales))

    def gain(self, h: torch.Tensor) -> torch.Tensor:
        """Equation (15): ``g = gamma_max tanh(W_g h)``."""
        return self.gamma_max * torch.tanh(self.w_g(h))

    def prepare(
        self,
        psi: torch.Tensor,  # (B, E) = psi(ā)
        h: torch.Tensor,  # (B, n, state_dim) planner state of each scale segment
        scale_ids: torch.Tensor,  # (n,) scale index of each segment
        seg: torch.Tensor | None,  # (N,) segment of each token, None when n == 1
    ) -> dict[str, torch.Tensor]:
        """The parts that do not change along the ODE: ``B_s psi(ā)``, ``g``, the state part of
        the mask MLP and ``eta_s``, spread to tokens."""
        basis = self.basis[scale_ids].to(psi.dtype)  # (n, dim, E)
        b = torch.einsum("nde,be->bnd", basis, psi)  # B_s psi(ā): (B, n, dim)
        g = self.gain(h)  # (B, n, out), eq. (15)
        return {
            "b": per_token(b, seg),
            "g": g,
            "g_tok": per_token(g, seg),
            "mask_h": per_token(self.mask_h(h), seg),
            "eta": per_token(self.eta_scale * self.eta[scale_ids].view(1, -1, 1), seg),  # (1, N, 1)
        }

    def forward(self, u: torch.Tensor, prep: dict[str, torch.Tensor]) -> ControlOut:
        """Residual for hidden features ``u (B, N, dim)`` (Algorithm 1)."""
        u_n = self.norm(u)
        phi = self.w_o(u_n * prep["b"].to(u_n.dtype))  # control atom, eq. (14)
        m = torch.sigmoid(self.mask_out(F.silu(self.mask_u(u_n) + prep["mask_h"])))  # eq. (15)
        eta = prep["eta"].to(phi.dtype)
        return ControlOut(eta * m * (prep["g_tok"] * phi), prep["g"], m)
