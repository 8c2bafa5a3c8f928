"""The multi-scale VQ tokenizer of the SAMPO baseline: the continuous tokenizer's encoder /
decoder family (``sampo.tokenizer.autoencoder``) with f^0 quantised into next-scale token maps
(``sampo.tokenizer.quantizer``), the discrete latent of the conference model SAMPO.

Public latents are those of the continuous tokenizer, so every consumer (latent cache, world
models, evaluation) takes either: ``encode`` returns the *quantised* base latent ``f_hat``
normalised by per-channel statistics, and ``decode`` reads it. The tokens themselves are
``encode_indices`` (one ``(side, side)`` map per scale, coarsest first) and ``embed_indices``
maps them back to the normalised ``f_hat``. ``save_pretrained`` writes the same two files as the
continuous tokenizer with the format ``sampo-vq-tokenizer/1``; ``Tokenizer.from_pretrained``
loads either kind.

Training (``sampo train-tokenizer ... model.kind=vq``): the reconstruction objective of the
continuous tokenizer (``sampo.tokenizer.losses``; no KL term) plus ``vq_weight`` times the
quantiser loss; the codebook perplexity, the codes used per batch, the dead codes of the last
restart window and the restarts are logged as ``vq_perplexity``, ``vq_used_codes``,
``vq_dead_codes`` and ``vq_restarted``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
import torch
import torch.nn as nn

from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.objective import ReconstructionObjective
from sampo.tokenizer.quantizer import MultiScaleQuantizer, Quantized
from sampo.tokenizer.vq_config import VQTokenizerConfig

FORMAT = "sampo-vq-tokenizer/1"


class VQTokenizer(Tokenizer):
    """E -> multi-scale residual quantisation -> D; latents in and out are normalised f_hat."""

    format_tag = FORMAT
    config_class = VQTokenizerConfig

    def __init__(self, cfg: VQTokenizerConfig) -> None:
        super().__init__(cfg)
        # the encoder's head gives f itself (C channels), not a posterior (mean, log-variance)
        self.encoder.net[-1] = nn.Conv2d(cfg.channels[-1], cfg.latent_channels, 1)
        self.quantizer = MultiScaleQuantizer(
            cfg.codebook_size, cfg.latent_channels, cfg.scales, cfg.beta, cfg.restart_every
        )

    @property
    def codebook_size(self) -> int:
        return self.cfg.codebook_size

    @property
    def tokens_per_frame(self) -> int:
        return self.quantizer.tokens_per_frame

    # ----------------------------------------------------------------------------- E, Q and D
    def pre_quant(self, x: torch.Tensor) -> torch.Tensor:
        """The continuous encoder output f ``(N, C, h, w)`` (raw) of float frames in [0, 1]."""
        return self.encoder.net(x * 2 - 1)

    def moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The raw quantised ``f_hat`` (and a zero log-variance, for the continuous interface)."""
        f = self.pre_quant(x).float()
        f_hat = self.quantizer.embed(self.quantizer.indices(f))
        return f_hat, torch.zeros_like(f_hat)

    def forward(self, x: torch.Tensor, sample: bool = True) -> tuple[torch.Tensor, Quantized]:
        """Training pass on float ``(N, 3, H, W)``: (unclamped reconstruction, quantiser result)."""
        q = self.quantizer(self.pre_quant(x))
        return self.decoder(q.latent), q

    # ----------------------------------------------------------------------------- tokens
    @torch.no_grad()
    def encode_indices(self, frames: torch.Tensor | np.ndarray) -> list[torch.Tensor]:
        """The tokens of frames: ``[(..., s, s)]`` int64 per scale, coarsest first."""
        x, lead = self.to_input(frames)
        maps = self.quantizer.indices(self.pre_quant(x).float())
        return [m.reshape(*lead, *m.shape[1:]) for m in maps]

    def embed_indices(self, indices: Sequence[torch.Tensor]) -> torch.Tensor:
        """Tokens ``[(..., s, s)]`` -> normalised ``f_hat (..., C, h, w)``, as ``encode`` gives."""
        lead = tuple(indices[0].shape[:-2])
        flat = [i.reshape(-1, *i.shape[-2:]).to(self.device) for i in indices]
        f0 = self.normalize(self.quantizer.embed(flat).float())
        return f0.reshape(*lead, *f0.shape[1:])


def build_tokenizer(cfg) -> Tokenizer:
    """The tokenizer of a config: ``VQTokenizer`` for ``kind: vq``, else the continuous one."""
    return VQTokenizer(cfg) if getattr(cfg, "kind", "continuous") == "vq" else Tokenizer(cfg)


class VQObjective(ReconstructionObjective):
    """The loss of a VQ tokenizer run on uint8 frames ``(B, H, W, 3)``: the continuous
    tokenizer's weighted L1 + MSE reconstruction (``TokenizerObjective``, without its KL term) +
    ``vq_weight`` * quantiser loss [+ ``lpips_weight`` * LPIPS], with the codebook statistics."""

    def __init__(self, model: VQTokenizer, cfg, lpips=None, background=None) -> None:
        super().__init__(model, cfg, lpips, background)
        self.vq_weight = cfg.vq_weight

    def forward(self, batch: torch.Tensor, state):
        x = self.images(batch)
        recon, q = self.model(x)
        rec = self.reconstruction(recon, x)
        loss = rec + self.vq_weight * q.loss
        terms = {
            "rec": rec.detach(),
            "vq": q.loss.detach(),
            "vq_perplexity": q.perplexity,
            "vq_used_codes": q.used.float(),
            "vq_dead_codes": float(q.dead),
            "vq_restarted": float(q.restarted),
        }
        return self.with_lpips(loss, terms, recon, x), terms


@torch.no_grad()
def codebook_report(model: VQTokenizer, source, indices: np.ndarray, batch: int = 256) -> dict:
    """Codebook usage on the frames ``indices`` of a ``FrameSource``: per scale the codes used and
    the perplexity of the code histogram, and the same over all scales."""
    v = model.codebook_size
    counts = torch.zeros(len(model.scales), v, dtype=torch.float64)
    for i in range(0, len(indices), batch):
        maps = model.encode_indices(source.get(indices[i : i + batch]))
        for s, m in enumerate(maps):
            counts[s] += torch.bincount(m.flatten().cpu(), minlength=v).double()

    def stats(c: torch.Tensor) -> tuple[int, float]:
        p = c / c.sum().clamp_min(1)
        ent = float(-(p[p > 0] * p[p > 0].log()).sum())
        return int((c > 0).sum()), round(math.exp(ent), 2)

    per = [stats(c) for c in counts]
    used, ppl = stats(counts.sum(0))
    return {
        "codebook_size": v,
        "used_codes": used,
        "perplexity": ppl,
        "used_codes_per_scale": [u for u, _ in per],
        "perplexity_per_scale": [p for _, p in per],
        "frames": int(len(indices)),
    }
