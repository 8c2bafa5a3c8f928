"""Next-scale token maps inside the SAMPO world model: a frozen copy of the VQ tokenizer's codebook
and latent statistics (buffers, saved with the model), so that the model turns the tokens it
predicts into latents without the tokenizer.

A frame is ``L = sum_k side_k^2`` tokens, coarsest scale first, each scale row-major
(:func:`flatten_tokens`). Following VAR, the input that predicts the tokens of scale k is the sum
of the code maps of the scales before it, ``f_hat_{<k} = sum_{j<k} P_up(e[idx_j])``, area-resized to
the grid of scale k (:meth:`Codebook.scale_inputs`); scale 1 has no input but the start token.
Latents handed out are normalised like the tokenizer's (``(f_hat - mean) / std``), so a SAMPO
rollout and ``VQTokenizer.encode`` live in the same space.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn as nn

from sampo.tokenizer.pyramid import p_down, p_up
from sampo.tokenizer.quantizer import nearest_code


def flatten_tokens(maps: Sequence[torch.Tensor]) -> torch.Tensor:
    """``[(..., s_k, s_k)]`` -> ``(..., L)``: coarsest scale first, each row-major."""
    return torch.cat([m.flatten(-2) for m in maps], dim=-1)


def split_tokens(flat: torch.Tensor, scales: Sequence[int]) -> list[torch.Tensor]:
    """The inverse of :func:`flatten_tokens`."""
    parts = flat.split([s * s for s in scales], dim=-1)
    return [p.unflatten(-1, (s, s)) for p, s in zip(parts, scales)]


def token_scales(scales: Sequence[int]) -> torch.Tensor:
    """The scale index of each of the L tokens of a frame: ``(L,)``."""
    return torch.cat([torch.full((s * s,), k, dtype=torch.long) for k, s in enumerate(scales)])


class Codebook(nn.Module):
    """Codes ``e (V, C)`` (raw, as in the tokenizer) and the per-channel latent statistics."""

    def __init__(self, codebook_size: int, channels: int, scales: Sequence[int]) -> None:
        super().__init__()
        self.scales = [int(s) for s in scales]
        self.register_buffer("codes", torch.zeros(codebook_size, channels))
        self.register_buffer("latent_mean", torch.zeros(channels))
        self.register_buffer("latent_std", torch.ones(channels))

    @torch.no_grad()
    def copy_from(self, tokenizer) -> None:
        """Take the codebook and statistics of a ``VQTokenizer``."""
        codes = tokenizer.quantizer.codebook.detach()
        if tuple(codes.shape) != tuple(self.codes.shape):
            raise ValueError(
                f"codebook {tuple(codes.shape)} of the tokenizer, the model expects "
                f"{tuple(self.codes.shape)}"
            )
        self.codes.copy_(codes)
        self.latent_mean.copy_(tokenizer.latent_mean)
        self.latent_std.copy_(tokenizer.latent_std)

    # ------------------------------------------------------------------ normalisation
    def _stat(self, t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
        return t.view(-1, 1, 1).to(like.device, like.dtype)

    def normalize(self, raw: torch.Tensor) -> torch.Tensor:
        return (raw - self._stat(self.latent_mean, raw)) / self._stat(self.latent_std, raw)

    def denormalize(self, z: torch.Tensor) -> torch.Tensor:
        return z * self._stat(self.latent_std, z) + self._stat(self.latent_mean, z)

    # ------------------------------------------------------------------ tokens -> latents
    def code_map(self, idx: torch.Tensor, side: int) -> torch.Tensor:
        """``P_up(e[idx])``: ``(N, s, s)`` -> raw ``(N, C, side, side)``."""
        e = self.codes[idx].movedim(-1, -3)
        return e if e.shape[-1] == side else p_up(e, side)

    def raw_sum(self, maps: Sequence[torch.Tensor]) -> torch.Tensor:
        """``f_hat = sum_k P_up(e[idx_k])`` (raw) of ``[(N, s_k, s_k)]``."""
        side = self.scales[-1]
        out = self.code_map(maps[0], side)
        for m in maps[1:]:
            out = out + self.code_map(m, side)
        return out

    def latent(self, maps: Sequence[torch.Tensor]) -> torch.Tensor:
        """The normalised base latent ``f_hat`` of one frame's token maps, ``(N, C, H, W)``."""
        return self.normalize(self.raw_sum(maps))

    def scale_input(self, partial_raw: torch.Tensor, k: int) -> torch.Tensor:
        """The input of scale ``k >= 1``: ``P_down(f_hat_{<k}, side_k) / std`` ``(N, C, s, s)``."""
        side = self.scales[k]
        x = partial_raw if partial_raw.shape[-1] == side else p_down(partial_raw, side)
        return x / self._stat(self.latent_std, x)

    def scale_inputs(self, maps: Sequence[torch.Tensor]) -> list[torch.Tensor]:
        """Teacher-forced inputs of scales 2..S from the true token maps of a frame."""
        side = self.scales[-1]
        out, partial = [], None
        for k in range(1, len(self.scales)):
            h = self.code_map(maps[k - 1], side)
            partial = h if partial is None else partial + h
            out.append(self.scale_input(partial, k))
        return out

    # ------------------------------------------------------------------ latents -> tokens
    @torch.no_grad()
    def quantize(self, z: torch.Tensor) -> list[torch.Tensor]:
        """Residual quantisation of a normalised latent ``(N, C, H, W)`` with these codes (as the
        tokenizer's quantiser does on its raw encoder output)."""
        rest = self.denormalize(z.float())
        n, side = rest.shape[0], self.scales[-1]
        maps = []
        for s in self.scales:
            r = rest if s == side else p_down(rest, s)
            idx = nearest_code(r.permute(0, 2, 3, 1).reshape(-1, r.shape[1]), self.codes)
            maps.append(idx.view(n, s, s))
            rest = rest - self.code_map(maps[-1], side)
        return maps

    def residual_cells(self, target_raw: torch.Tensor, partial_raw: torch.Tensor | None, k: int):
        """``r_k = P_down(w - f_hat_{<k})`` per cell of scale k, in normalised units: ``(N, s^2,
        C)``, and the codes in the same units ``(V, C)`` (for rectification)."""
        rest = target_raw if partial_raw is None else target_raw - partial_raw
        side = self.scales[k]
        r = rest if rest.shape[-1] == side else p_down(rest, side)
        std = self.latent_std.to(r.device, r.dtype)
        cells = r.flatten(2).transpose(1, 2) / std
        return cells, self.codes.to(r.dtype) / std
