"""Multi-scale residual vector quantisation (VAR-style next-scale token maps), the discrete latent
of the conference model SAMPO that SAMPO++ replaces by the continuous pyramid of section III-B.

A base latent f ``(N, C, H, W)`` becomes one token map per scale, coarsest first
(``scales = (1, 2, 4, 8)`` for an 8x8 f): with ``rest_1 = f``,

    idx_k   = argmin_j || P_down(rest_k, side_k) - e_j ||           (nearest code per cell)
    h_k     = P_up(e[idx_k], H)                                      (back to the base grid)
    rest_{k+1} = rest_k - h_k,         f_hat = sum_k h_k,

so ``f - f_hat = rest_{S+1}`` and every scale codes what the coarser ones left. One codebook
``e (V, C)`` is shared by all scales. Training uses the straight-through estimator
``f + sg(f_hat - f)`` (the decoder's gradient reaches the encoder unchanged) and, per scale, the
codebook and commitment terms ``||f_hat_k - sg(f)||^2 + beta ||sg(f_hat_k) - f||^2`` on the
running sum f_hat_k.

Against codebook collapse, a code that no token chose during ``restart_every`` training calls is
dead and restarted on a residual vector of the current batch (chosen at random; process 0's
choice is broadcast when several processes train). Usage statistics of every call (perplexity,
codes used) are returned for logging.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import torch
import torch.distributed as dist
import torch.nn as nn
import torch.nn.functional as F

from sampo.tokenizer.pyramid import check_scales, p_down, p_up


@dataclass
class Quantized:
    """The result of one quantiser call on ``(N, C, H, W)``."""

    latent: torch.Tensor  # (N, C, H, W): f_hat, straight-through in training (f + sg(f_hat - f))
    indices: list[torch.Tensor]  # [(N, side_k, side_k)] int64 token maps, coarsest first
    loss: torch.Tensor  # codebook + beta * commitment, mean over scales (0-dim)
    perplexity: torch.Tensor  # exp(entropy) of the code histogram of this call, all scales
    used: torch.Tensor  # distinct codes chosen in this call
    dead: int  # codes no token chose during the last completed restart window
    restarted: int  # codes restarted by this call


def nearest_code(vectors: torch.Tensor, codebook: torch.Tensor) -> torch.Tensor:
    """Index of the nearest code (squared L2) of each row: ``(M, C) x (V, C) -> (M,)``."""
    d = (
        vectors.pow(2).sum(1, keepdim=True)
        - 2 * vectors @ codebook.t()
        + codebook.pow(2).sum(1).unsqueeze(0)
    )
    return d.argmin(1)


def _cells(x: torch.Tensor) -> torch.Tensor:
    """``(N, C, h, w) -> (N h w, C)``, row-major cells."""
    return x.permute(0, 2, 3, 1).reshape(-1, x.shape[1])


class MultiScaleQuantizer(nn.Module):
    def __init__(
        self,
        codebook_size: int,
        channels: int,
        scales: Sequence[int],
        beta: float = 0.25,
        restart_every: int = 100,
    ) -> None:
        super().__init__()
        self.scales = check_scales(scales)
        self.codebook_size, self.channels = codebook_size, channels
        self.beta, self.restart_every = beta, restart_every
        self.codebook = nn.Parameter(torch.randn(codebook_size, channels))
        # codes chosen since the last restart check, and training calls since then
        self.register_buffer("window_counts", torch.zeros(codebook_size))
        self.register_buffer("window_calls", torch.zeros(1, dtype=torch.long))
        self.register_buffer("last_dead", torch.zeros(1, dtype=torch.long))
        # 0 until the codebook has been initialised from the first training batch
        self.register_buffer("initialized", torch.zeros(1, dtype=torch.long))

    @property
    def tokens_per_frame(self) -> int:
        return sum(s * s for s in self.scales)

    # ------------------------------------------------------------------ indices <-> latents
    def embed(self, indices: Sequence[torch.Tensor], upto: int | None = None) -> torch.Tensor:
        """``f_hat = sum_k P_up(e[idx_k])`` over the first ``upto`` scales (all by default):
        ``[(N, s_k, s_k)] -> (N, C, H, W)``."""
        side = self.scales[-1]
        out = None
        for idx in indices[: len(self.scales) if upto is None else upto]:
            h = self.code_map(idx, side)
            out = h if out is None else out + h
        if out is None:
            raise ValueError("embed: no token map given")
        return out

    def code_map(self, idx: torch.Tensor, side: int) -> torch.Tensor:
        """``h_k = P_up(e[idx_k], side)``: ``(..., s, s)`` indices -> ``(..., C, side, side)``."""
        e = F.embedding(idx, self.codebook).movedim(-1, -3)  # (..., C, s, s)
        return e if e.shape[-1] == side else p_up(e, side)

    @torch.no_grad()
    def indices(self, f: torch.Tensor) -> list[torch.Tensor]:
        """The token maps of ``f (N, C, H, W)`` (no statistics, no restarts)."""
        return self._quantize(f.float(), self.codebook.float())[1]

    def _quantize(self, f: torch.Tensor, codebook: torch.Tensor):
        """Residual quantisation of ``f`` against ``codebook``: the running sums ``f_hat_k``, the
        index maps and the residual vectors each scale quantised."""
        n, side = f.shape[0], f.shape[-1]
        rest, f_hat = f.detach(), torch.zeros_like(f)
        sums, maps, residuals = [], [], []
        for s in self.scales:
            r = _cells(p_down(rest, s) if s != side else rest)  # (N s s, C)
            idx = nearest_code(r.detach(), codebook.detach())
            e = codebook[idx].view(n, s, s, -1).permute(0, 3, 1, 2)  # grad to the codebook
            h = e if s == side else p_up(e, side)
            f_hat = f_hat + h
            rest = rest - h.detach()
            sums.append(f_hat)
            maps.append(idx.view(n, s, s))
            residuals.append(r.detach())
        return sums, maps, residuals

    # ------------------------------------------------------------------ training pass
    def forward(self, f: torch.Tensor) -> Quantized:
        """Quantise ``f (N, C, H, W)`` (fp32 inside); in training also update usage, initialise
        the codebook on the first call and restart dead codes."""
        if f.shape[1] != self.channels or f.shape[-1] != self.scales[-1] or f.dim() != 4:
            raise ValueError(
                f"quantiser: expected (N, {self.channels}, {self.scales[-1]}, "
                f"{self.scales[-1]}), got {tuple(f.shape)}"
            )
        with torch.autocast(f.device.type, enabled=False):
            f = f.float()
            if self.training and not int(self.initialized):
                self._init_from(f)
            sums, maps, residuals = self._quantize(f, self.codebook)
            f_hat = sums[-1]
            loss = f.new_zeros(())
            for part in sums:
                loss = (
                    loss + F.mse_loss(part, f.detach()) + self.beta * F.mse_loss(part.detach(), f)
                )
            loss = loss / len(sums)
            flat = torch.cat([m.flatten() for m in maps])
            counts = torch.bincount(flat, minlength=self.codebook_size).float()
            p = counts / counts.sum()
            perplexity = torch.exp(-(p * torch.log(p.clamp_min(1e-12))).sum())
            used = (counts > 0).sum()
            dead = restarted = 0
            if self.training:
                dead, restarted = self._track(counts, torch.cat(residuals))
            latent = f + (f_hat - f).detach() if self.training else f_hat
        return Quantized(latent, maps, loss, perplexity.detach(), used, dead, restarted)

    # ------------------------------------------------------------------ collapse guard
    @torch.no_grad()
    def _init_from(self, f: torch.Tensor) -> None:
        """Codes drawn from the base-latent vectors of the first training batch."""
        vec = _cells(f)
        pick = torch.randint(0, len(vec), (self.codebook_size,), device=vec.device)
        noise = 0.01 * vec.std() * torch.randn_like(vec[pick])
        self.codebook.data.copy_(self._shared(vec[pick] + noise))
        self.initialized.fill_(1)

    @torch.no_grad()
    def _track(self, counts: torch.Tensor, residuals: torch.Tensor) -> tuple[int, int]:
        self.window_counts += counts
        self.window_calls += 1
        if self.restart_every <= 0 or int(self.window_calls) < self.restart_every:
            return int(self.last_dead), 0
        dead_mask = self._shared(self.window_counts) == 0
        dead = int(dead_mask.sum())
        self.last_dead.fill_(dead)
        if dead:
            pick = torch.randint(0, len(residuals), (dead,), device=residuals.device)
            new = residuals[pick] + 0.01 * residuals.std() * torch.randn_like(residuals[pick])
            fresh = self.codebook.data.clone()
            fresh[dead_mask] = new
            self.codebook.data.copy_(self._shared(fresh))
        self.window_counts.zero_()
        self.window_calls.zero_()
        return dead, dead

    @staticmethod
    def _shared(t: torch.Tensor) -> torch.Tensor:
        """Process 0's tensor on every process (a no-op in a single process)."""
        if dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1:
            t = t.contiguous()
            dist.broadcast(t, src=0)
        return t
