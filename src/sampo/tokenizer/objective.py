"""The tokenizer's training loss as the module the engine wraps (paper section III-B).

``TokenizerObjective`` trains E / D of eq. (1) (the paper gives no objective for them): L1 + MSE
reconstruction, weighted up on edges and (given the static background of the training frames) on
the moving foreground, + kl_weight * KL(q(f^0 | x) || N(0, I)) [+ lpips_weight * LPIPS]. It holds
the trained ``Tokenizer`` (``model``), the frozen LPIPS network when that term is on, and the
background frame as a buffer, so that Accelerate's ``prepare`` places them all on the device.
The encoder / decoder run under the engine's autocast, the loss terms in fp32; the terms rec,
kl [, lpips] are logged.
"""

from __future__ import annotations

from collections.abc import Callable

import torch

from sampo.engine.objective import Objective
from sampo.engine.state import StepState
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerTrainConfig
from sampo.tokenizer.frames import FrameSource
from sampo.tokenizer.losses import background_frame, kl_loss, reconstruction_loss


def to_float(frames, device: torch.device) -> torch.Tensor:
    """uint8 ``(N, H, W, 3)`` (numpy) -> float ``(N, 3, H, W)`` in [0, 1] on ``device``."""
    return torch.from_numpy(frames).to(device).permute(0, 3, 1, 2).float().div_(255.0)


def lpips_network(cfg: TokenizerTrainConfig, say: Callable[[str], None]) -> torch.nn.Module | None:
    """The frozen LPIPS network if wanted and installed, else None (with a printed note)."""
    if cfg.lpips_weight <= 0:
        return None
    try:
        from sampo.metrics.lpips import get_lpips_model

        return get_lpips_model("alex")
    except (ImportError, FileNotFoundError, OSError, ValueError) as exc:
        say(f"note: LPIPS term disabled (lpips_weight -> 0): {exc}; run `sampo setup-metrics`")
        return None


def training_background(cfg: TokenizerTrainConfig, source: FrameSource) -> torch.Tensor | None:
    """The static background of the training frames (per-pixel median of a spread sample), for
    the foreground term of the loss; None when that term is off."""
    if cfg.foreground_weight <= 0:
        return None
    idx = source.spread(min(len(source), cfg.stats_frames))
    return background_frame(to_float(source.get(idx), torch.device("cpu")))


class ReconstructionObjective(Objective):
    """The image terms of both tokenizers' losses on uint8 frames ``(B, H, W, 3)``: the
    edge-weighted L1 + MSE reconstruction (with its foreground term), computed in float32, and
    ``lpips_weight`` * LPIPS when an LPIPS network is given."""

    frozen = ("lpips",)

    def __init__(self, model, cfg, lpips=None, background=None) -> None:
        super().__init__(model)
        self.weights = (cfg.l1_weight, cfg.mse_weight, cfg.edge_weight)
        self.foreground_weight = cfg.foreground_weight
        self.lpips_weight = cfg.lpips_weight
        self.lpips = lpips.eval().requires_grad_(False) if lpips is not None else None
        self.register_buffer("background", background, persistent=False)

    @staticmethod
    def images(batch: torch.Tensor) -> torch.Tensor:
        """uint8 ``(B, H, W, 3)`` -> float ``(B, 3, H, W)`` in [0, 1]."""
        return batch.permute(0, 3, 1, 2).float().div_(255.0)

    def reconstruction(self, recon: torch.Tensor, x: torch.Tensor) -> torch.Tensor:
        l1, mse, edge = self.weights
        with torch.autocast(x.device.type, enabled=False):
            return reconstruction_loss(
                recon, x, l1, mse, edge,
                background=self.background, foreground_weight=self.foreground_weight,
            )  # fmt: skip

    def with_lpips(self, loss, terms: dict, recon: torch.Tensor, x: torch.Tensor):
        """``loss`` plus the LPIPS term (recorded in ``terms``) when there is a network."""
        if self.lpips is None:
            return loss
        lp = self.lpips(recon.float() * 2 - 1, x * 2 - 1).mean().float()
        terms["lpips"] = lp.detach()
        return loss + self.lpips_weight * lp


class TokenizerObjective(ReconstructionObjective):
    """The loss on a batch of uint8 frames ``(B, H, W, 3)``; see the module docstring."""

    def __init__(
        self,
        model: Tokenizer,
        cfg: TokenizerTrainConfig,
        lpips: torch.nn.Module | None = None,
        background: torch.Tensor | None = None,
    ) -> None:
        super().__init__(model, cfg, lpips, background)
        self.kl_weight = cfg.model.kl_weight

    def forward(self, batch: torch.Tensor, state: StepState):
        x = self.images(batch)
        recon, mean, logvar = self.model(x)
        rec = self.reconstruction(recon, x)
        with torch.autocast(x.device.type, enabled=False):
            kl = kl_loss(mean, logvar)
        loss = rec + self.kl_weight * kl
        terms = {"rec": rec.detach(), "kl": kl.detach()}
        return self.with_lpips(loss, terms, recon, x), terms
