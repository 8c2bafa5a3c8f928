"""The visual tokenizer E / D of paper section III-B: a frame <-> its continuous latent pyramid.

Equation (1): ``z = E(o) = {z^s}``; the encoder gives the base latent f^0 and equation (3)
(``sampo.tokenizer.pyramid``) derives the coarser scales. The decoder D reads the finest scale.

Shape of the network, chosen for CPU cost: a space-to-depth stem (2x2 pixels -> 12 channels) so no
encoder layer runs at full resolution, residual blocks at H/2 .. H/d, and a diagonal-Gaussian
posterior (mean, log-variance) on f^0 regularised by a light KL term so the latent space is smooth
enough for flow matching. The decoder mirrors it, with most capacity at low resolution and a light
full-resolution head after a depth-to-space step.

``encode`` returns f^0 normalised by per-channel statistics measured on training frames and stored
with the weights, so the world model sees latents of roughly unit scale.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch
import torch.nn as nn

from sampo.core.io import (
    atomic_save_safetensors,
    atomic_write_json,
    load_checked_state,
    read_json,
    state_fingerprint,
)
from sampo.core.media import to_uint8  # noqa: F401 (decoded frames -> uint8, imported from here)
from sampo.tokenizer.config import TokenizerConfig
from sampo.tokenizer.pyramid import build_pyramid

CONFIG_FILE = "tokenizer.json"
WEIGHTS_FILE = "tokenizer.safetensors"
FORMAT = "sampo-tokenizer/1"
_STD_FLOOR = 1e-4


def _norm(channels: int, groups: int) -> nn.Module:
    return nn.GroupNorm(groups, channels) if groups else nn.Identity()


class ResBlock(nn.Module):
    """norm -> SiLU -> conv3x3 -> norm -> SiLU -> conv3x3, plus the input (identity at init)."""

    def __init__(self, channels: int, groups: int) -> None:
        super().__init__()
        self.body = nn.Sequential(
            _norm(channels, groups),
            nn.SiLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
            _norm(channels, groups),
            nn.SiLU(),
            nn.Conv2d(channels, channels, 3, padding=1),
        )
        nn.init.zeros_(self.body[-1].weight)
        nn.init.zeros_(self.body[-1].bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.body(x)


class Encoder(nn.Module):
    """E: ``(N, 3, H, W)`` in [0, 1] -> posterior mean and log-variance ``(N, C, H/d, W/d)``."""

    def __init__(self, cfg: TokenizerConfig) -> None:
        super().__init__()
        ch, g = cfg.channels, cfg.norm_groups
        layers: list[nn.Module] = [nn.PixelUnshuffle(2), nn.Conv2d(12, ch[0], 3, padding=1)]
        for level, width in enumerate(ch):
            if level > 0:  # halve the resolution
                layers.append(nn.Conv2d(ch[level - 1], width, 3, stride=2, padding=1))
            layers += [ResBlock(width, g) for _ in range(cfg.enc_blocks[level])]
        layers += [_norm(ch[-1], g), nn.SiLU(), nn.Conv2d(ch[-1], 2 * cfg.latent_channels, 1)]
        self.net = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mean, logvar = self.net(x * 2 - 1).chunk(2, dim=1)
        return mean, logvar.clamp(-30.0, 10.0)


class Decoder(nn.Module):
    """D: base latent ``(N, C, H/d, W/d)`` (unnormalised) -> frame ``(N, 3, H, W)`` in ~[0, 1]."""

    def __init__(self, cfg: TokenizerConfig) -> None:
        super().__init__()
        ch, g = cfg.channels, cfg.norm_groups
        layers: list[nn.Module] = [nn.Conv2d(cfg.latent_channels, ch[-1], 3, padding=1)]
        for level in reversed(range(len(ch))):
            layers += [ResBlock(ch[level], g) for _ in range(cfg.dec_blocks[level])]
            if level > 0:  # double the resolution
                layers += [
                    nn.Upsample(scale_factor=2, mode="nearest"),
                    nn.Conv2d(ch[level], ch[level - 1], 3, padding=1),
                ]
        layers += [_norm(ch[0], g), nn.SiLU()]
        head = cfg.head_channels
        if head:  # depth-to-space to full resolution, then one light full-resolution conv
            layers += [
                nn.Conv2d(ch[0], 4 * head, 3, padding=1),
                nn.PixelShuffle(2),
                nn.SiLU(),
                nn.Conv2d(head, 3, 3, padding=1),
            ]
        else:
            layers += [nn.Conv2d(ch[0], 12, 3, padding=1), nn.PixelShuffle(2)]
        self.net = nn.Sequential(*layers)
        nn.init.constant_(self.net[-1 if head else -2].bias, 0.5)

    def forward(self, z: torch.Tensor) -> torch.Tensor:
        return self.net(z)


class Tokenizer(nn.Module):
    """Continuous pyramidal tokenizer: ``encode`` (E, eq. 1), ``encode_pyramid`` (eq. 3),
    ``decode``.

    Latents handed out and taken in are *normalised* f^0: ``(mean - latent_mean) / latent_std``
    per channel. Inputs may carry any leading dimensions, e.g. ``(B, T, H, W, 3)``.
    """

    format_tag = FORMAT  # the 'format' of tokenizer.json; the VQ tokenizer has its own
    config_class = TokenizerConfig

    def __init__(self, cfg: TokenizerConfig) -> None:
        super().__init__()
        cfg.validate()
        self.cfg = cfg
        self.encoder = Encoder(cfg)
        self.decoder = Decoder(cfg)
        self.register_buffer("latent_mean", torch.zeros(cfg.latent_channels))
        self.register_buffer("latent_std", torch.ones(cfg.latent_channels))

    # ----------------------------------------------------------------------------- properties
    @property
    def scales(self) -> tuple[int, ...]:
        return tuple(self.cfg.scales)

    @property
    def latent_channels(self) -> int:
        return self.cfg.latent_channels

    @property
    def latent_shape(self) -> tuple[int, int, int]:
        """Shape ``(C, h, w)`` of one frame's base latent f^0."""
        s = self.cfg.latent_size
        return (self.cfg.latent_channels, s, s)

    @property
    def device(self) -> torch.device:
        return self.latent_mean.device

    # ----------------------------------------------------------------------------- inputs
    def to_input(self, frames: torch.Tensor | np.ndarray) -> tuple[torch.Tensor, tuple[int, ...]]:
        """Frames -> float ``(N, 3, H, W)`` in [0, 1] on the model's device, and the leading shape.

        uint8 frames are channels-last ``(..., H, W, 3)`` (as stored); float frames are
        channels-first ``(..., 3, H, W)`` in [0, 1] (as ``decode`` returns them).
        """
        if isinstance(frames, np.ndarray):
            arr = np.asarray(frames)
            x = torch.from_numpy(arr if arr.flags.writeable else arr.copy())  # memmaps: copy
        else:
            x = frames
        size = self.cfg.image_size
        if x.dtype == torch.uint8:
            if x.ndim < 4 or tuple(x.shape[-3:]) != (size, size, 3):
                raise ValueError(
                    f"uint8 frames must be (..., {size}, {size}, 3), got {tuple(x.shape)}"
                )
            lead = tuple(x.shape[:-3])
            x = x.reshape(-1, size, size, 3).to(self.device).permute(0, 3, 1, 2).float() / 255.0
        elif x.is_floating_point():
            if x.ndim < 4 or tuple(x.shape[-3:]) != (3, size, size):
                raise ValueError(
                    f"float frames must be (..., 3, {size}, {size}) in [0, 1], got {tuple(x.shape)}"
                )
            lead = tuple(x.shape[:-3])
            x = x.reshape(-1, 3, size, size).to(self.device, torch.float32)
        else:
            raise ValueError(f"frames must be uint8 or floating point, got {x.dtype}")
        return x.contiguous(), lead

    # ----------------------------------------------------------------------------- E and D
    def moments(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Unnormalised posterior mean and log-variance of f^0 for float ``(N, 3, H, W)``."""
        return self.encoder(x)

    def normalize(self, f0_raw: torch.Tensor) -> torch.Tensor:
        """Raw f^0 ``(..., C, h, w)`` -> normalised f^0 (per-channel statistics)."""
        mean = self.latent_mean.view(-1, 1, 1).to(f0_raw.dtype)
        std = self.latent_std.view(-1, 1, 1).to(f0_raw.dtype)
        return (f0_raw - mean) / std

    def denormalize(self, f0: torch.Tensor) -> torch.Tensor:
        mean = self.latent_mean.view(-1, 1, 1).to(f0.dtype)
        std = self.latent_std.view(-1, 1, 1).to(f0.dtype)
        return f0 * std + mean

    def encode(self, frames: torch.Tensor | np.ndarray) -> torch.Tensor:
        """E: frames -> normalised base latent f^0 ``(..., C, h, w)`` (posterior mean)."""
        x, lead = self.to_input(frames)
        mean, _ = self.moments(x)
        f0 = self.normalize(mean.float())
        return f0.reshape(*lead, *f0.shape[1:])

    def encode_pyramid(self, frames: torch.Tensor | np.ndarray) -> list[torch.Tensor]:
        """Equations (1) and (3): ``[z^1, ..., z^S]`` coarsest first, each ``(..., C, s, s)``."""
        return build_pyramid(self.encode(frames), self.scales)

    def decode(self, f0: torch.Tensor) -> torch.Tensor:
        """D: normalised f^0 ``(..., C, h, w)`` -> frames ``(..., 3, H, W)`` float in [0, 1]."""
        if tuple(f0.shape[-3:]) != self.latent_shape:
            raise ValueError(f"latent must be (..., {self.latent_shape}), got {tuple(f0.shape)}")
        lead = tuple(f0.shape[:-3])
        z = self.denormalize(f0.reshape(-1, *self.latent_shape).to(self.device, torch.float32))
        out = self.decoder(z).float().clamp(0.0, 1.0)
        return out.reshape(*lead, *out.shape[1:])

    def decode_pyramid(self, pyramid: Sequence[torch.Tensor]) -> torch.Tensor:
        """The decoder reads the finest scale z^S = f^0 of a pyramid (coarsest first)."""
        return self.decode(pyramid[-1])

    def forward(
        self, x: torch.Tensor, sample: bool = True
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Training pass on float ``(N, 3, H, W)``: (unclamped reconstruction, mean, logvar)."""
        mean, logvar = self.moments(x)
        z = mean + torch.randn_like(mean) * (0.5 * logvar).exp() if sample else mean
        return self.decoder(z), mean, logvar

    @torch.no_grad()
    def set_latent_stats(self, raw_means: torch.Tensor) -> None:
        """Per-channel statistics of raw f^0 ``(N, C, h, w)`` measured on training frames."""
        c = self.cfg.latent_channels
        flat = raw_means.float().transpose(0, 1).reshape(c, -1)
        self.latent_mean.copy_(flat.mean(1))
        self.latent_std.copy_(flat.std(1).clamp_min(_STD_FLOOR))

    # ----------------------------------------------------------------------------- persistence
    def fingerprint(self) -> str:
        """A short hash of the config and every weight and statistic: changes when any does."""
        return state_fingerprint(asdict(self.cfg), self.state_dict())

    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``tokenizer.json`` (config, statistics, fingerprint) and safetensors weights."""
        directory = Path(directory)
        fp = self.fingerprint()
        atomic_save_safetensors(self.state_dict(), directory / WEIGHTS_FILE, metadata={"fp": fp})
        atomic_write_json(
            directory / CONFIG_FILE,
            {
                "format": self.format_tag,
                "config": asdict(self.cfg),
                "latent_mean": self.latent_mean.tolist(),
                "latent_std": self.latent_std.tolist(),
                "fingerprint": fp,
            },
        )
        return directory

    @classmethod
    def from_pretrained(
        cls, directory: str | Path, device: str | torch.device = "cpu"
    ) -> Tokenizer:
        """Load a tokenizer written by ``save_pretrained`` (or the ``tokenizer/`` folder of a
        ``train-tokenizer`` run directory), frozen in eval mode; errors name the file and field."""

        directory = Path(directory)
        if (
            not (directory / CONFIG_FILE).exists()
            and (directory / "tokenizer" / CONFIG_FILE).exists()
        ):
            directory = directory / "tokenizer"  # a train-tokenizer run directory
        meta = read_json(directory / CONFIG_FILE, what="tokenizer config")
        path = directory / CONFIG_FILE
        fmt = meta.get("format") if isinstance(meta, dict) else None
        if fmt != cls.format_tag:
            other = _tokenizer_classes().get(fmt)
            if other is not None and issubclass(other, cls):  # e.g. a VQ tokenizer's directory
                return other.from_pretrained(directory, device)
            raise ValueError(f"{path}: field 'format' must be {cls.format_tag!r}")
        if not isinstance(meta.get("config"), dict):
            raise ValueError(f"{path}: missing field 'config'")
        try:
            cfg = cls.config_class(**meta["config"])
        except TypeError as exc:
            raise ValueError(f"{path}: field 'config': {exc}") from None
        model = cls(cfg)
        weights = directory / WEIGHTS_FILE
        load_checked_state(weights, model, "tokenizer", path)
        fp = meta.get("fingerprint")
        if fp is not None and fp != model.fingerprint():
            raise ValueError(
                f"{path}: field 'fingerprint' {fp} does not match the weights in {weights}"
            )
        return model.to(device).eval().requires_grad_(False)


def _tokenizer_classes() -> dict[str, type[Tokenizer]]:
    """Every tokenizer class by the format tag of its ``tokenizer.json``."""
    from sampo.tokenizer.vq import VQTokenizer

    return {Tokenizer.format_tag: Tokenizer, VQTokenizer.format_tag: VQTokenizer}
