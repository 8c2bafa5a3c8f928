"""Pyramid-Consistent RoPE (paper section III-E, equations 19-21) and its two ablations.

A token has coordinates (t, s, h, w): video time, scale index, and grid cell on scale s. The
rotary channels of each attention head are split into disjoint groups, so the three rotations of
equation (21) commute: ``R_t(t)`` (temporal), ``R_s(s)`` (scale) and ``R_p^{Omega_s}(p)``
(spatial, one group per axis).

- ``pc`` (PC-RoPE): the spatial coordinate is resolution-normalised, ``p = ((h + .5) / H_s,
  (w + .5) / W_s)`` (eq. 19), and the frequency bank is masked per scale, ``Omega_s = M_s Omega``
  (eq. 20): the bank runs from pi (half a turn across the frame) to pi * H_S (the finest grid's
  Nyquist rate) and scale s opens the frequencies up to its own Nyquist rate pi * H_s, so coarse
  scales keep the low-frequency channels and finer scales progressively open higher ones. A
  closed channel is not rotated. Two tokens at the same normalised position on different scales
  thus get the same phase on every channel open on both.
- ``scale_index`` (the "legacy" coordinates of Table V): integer grid positions (h, w) with the
  usual geometric bank for every scale, plus the scale rotation.
- ``none``: no rotation.

Tokens without a spatial position (the planner's action and readout tokens) get no spatial
rotation.
"""

from __future__ import annotations

import math

import torch


class PyramidRope:
    """Builds per-token rotation angles and applies them to queries and keys."""

    def __init__(
        self,
        head_dim: int,
        mode: str,
        scales: list[int],
        time_base: float = 100.0,
        scale_base: float = 10.0,
        grid_base: float = 100.0,
    ) -> None:
        if head_dim % 2:
            raise ValueError(f"rotary head width must be even, got {head_dim}")
        pairs = head_dim // 2
        if mode != "none" and pairs < 4:
            raise ValueError(f"rope={mode!r} needs a head width >= 8, got {head_dim}")
        self.mode, self.pairs, self.sides = mode, pairs, list(scales)
        self.n_time = max(1, pairs // 4)
        self.n_scale = max(1, pairs // 8)
        self.n_space = (pairs - self.n_time - self.n_scale) // 2
        j = torch.arange(self.n_time, dtype=torch.float32)
        self.time_freq = time_base ** (-j / self.n_time)  # (n_time,)
        j = torch.arange(self.n_scale, dtype=torch.float32)
        self.scale_freq = scale_base ** (-j / self.n_scale)  # (n_scale,)
        i = torch.arange(self.n_space, dtype=torch.float32)
        if mode == "pc":
            finest = float(self.sides[-1])
            expo = i / max(1, self.n_space - 1)
            self.space_freq = math.pi * finest**expo  # Omega: pi .. pi * H_S
            nyquist = torch.tensor([math.pi * side for side in self.sides]).unsqueeze(1)
            self.space_mask = (self.space_freq.unsqueeze(0) <= nyquist * (1 + 1e-6)).float()
        else:
            self.space_freq = grid_base ** (-i / max(1, self.n_space))
            self.space_mask = torch.ones(len(self.sides), self.n_space)

    # -------------------------------------------------------------------- coordinates
    def angles(
        self,
        t: torch.Tensor,
        s: torch.Tensor,
        h: torch.Tensor,
        w: torch.Tensor,
        spatial: torch.Tensor,
        side: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """Angles ``(N, pairs)`` for tokens with time ``t``, scale ``s`` (0-based), grid cell
        ``(h, w)``, and ``spatial`` (bool: the token has a grid position). ``side`` is the side of
        the token grid (default: the scale's own; a patch-embedded scale has a coarser grid)."""
        n = t.shape[0]
        out = torch.zeros(n, self.pairs)
        if self.mode == "none":
            return out
        a, b = 0, self.n_time
        out[:, a:b] = t.float().unsqueeze(1) * self.time_freq
        a, b = b, b + self.n_scale
        out[:, a:b] = s.float().unsqueeze(1) * self.scale_freq
        sc = s.long().clamp(0, len(self.sides) - 1)
        if self.mode == "pc":
            if side is None:
                side = torch.tensor(self.sides, dtype=torch.float32)[sc]
            side = side.float()
            ph, pw = (h.float() + 0.5) / side, (w.float() + 0.5) / side  # eq. (19)
        else:
            ph, pw = h.float(), w.float()
        freq = self.space_freq.unsqueeze(0) * self.space_mask[sc]  # eq. (20): (N, n_space)
        freq = freq * spatial.float().unsqueeze(1)
        a, b = b, b + self.n_space
        out[:, a:b] = ph.unsqueeze(1) * freq
        a, b = b, b + self.n_space
        out[:, a:b] = pw.unsqueeze(1) * freq
        return out

    def grid_coords(self, scale: int, side: int | None = None) -> tuple[torch.Tensor, torch.Tensor]:
        """Row and column indices ``(side * side,)`` of a token grid (default: the scale's own
        ``H_s x W_s``), row-major."""
        side = side or self.sides[scale]
        hh, ww = torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij")
        return hh.reshape(-1), ww.reshape(-1)

    # -------------------------------------------------------------------- rotation
    @staticmethod
    def cos_sin(angles: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.cos(angles), torch.sin(angles)

    def apply(self, x: torch.Tensor, cos: torch.Tensor, sin: torch.Tensor) -> torch.Tensor:
        """Rotate ``x (B, heads, N, head_dim)`` with ``cos, sin (N, pairs)`` (eq. 21)."""
        if self.mode == "none":
            return x
        p = self.pairs
        xf = x.float()
        x1, x2 = xf[..., :p], xf[..., p : 2 * p]
        out = torch.cat([x1 * cos - x2 * sin, x1 * sin + x2 * cos, xf[..., 2 * p :]], dim=-1)
        return out.to(x.dtype)
