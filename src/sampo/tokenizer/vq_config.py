"""Typed configs of the multi-scale VQ tokenizer of the SAMPO baseline (``model.kind=vq``).

``VQTokenizerConfig`` is the continuous tokenizer's architecture (``TokenizerConfig``: the same
encoder / decoder family) plus the codebook of :mod:`sampo.tokenizer.quantizer`;
``VQTokenizerTrainConfig`` is a ``TokenizerTrainConfig`` whose ``model`` is that config, plus the
weight of the quantiser's loss. ``load_tokenizer_config`` picks the class from ``model.kind`` (an
override, else the preset's), so ``sampo train-tokenizer ... model.kind=vq``
trains the VQ tokenizer and everything else stays as it was: the continuous tokenizer is the
default and its config has no ``kind`` key (its fingerprints do not change).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sampo.core.config import ConfigError, load_config, read_preset
from sampo.tokenizer.config import TokenizerConfig, TokenizerTrainConfig, check_moved_keys
from sampo.tokenizer.config import load_tokenizer_config as _load_base

KINDS = ("continuous", "vq")


@dataclass
class VQTokenizerConfig(TokenizerConfig):
    """E / D of ``TokenizerConfig`` with f^0 quantised by a multi-scale residual codebook.

    ``kl_weight`` is not used (there is no posterior); ``latent_channels`` is the code width."""

    kind: str = "vq"
    codebook_size: int = 512  # V: codes shared by every scale
    beta: float = 0.25  # commitment weight of the quantiser loss
    restart_every: int = 100  # training calls per dead-code check (0: no restarts)

    def validate(self) -> None:
        super().validate()
        if self.kind != "vq":
            raise ConfigError(f"tokenizer.model.kind: must be 'vq' here, got {self.kind!r}")
        if not 2 <= self.codebook_size <= 32768:
            raise ConfigError(
                f"tokenizer.model.codebook_size: must be in [2, 32768], got {self.codebook_size}"
            )
        if self.beta < 0 or self.restart_every < 0:
            raise ConfigError("tokenizer.model.beta and restart_every must be >= 0")


@dataclass
class VQTokenizerTrainConfig(TokenizerTrainConfig):
    """A tokenizer run whose model is the VQ tokenizer; ``vq_weight`` scales its quantiser loss."""

    model: VQTokenizerConfig = field(default_factory=VQTokenizerConfig)
    vq_weight: float = 1.0

    def validate(self) -> None:
        super().validate()
        if self.vq_weight < 0:
            raise ConfigError(f"tokenizer.vq_weight: must be >= 0, got {self.vq_weight}")


def model_kind(raw: dict[str, Any], overrides: list[str] = ()) -> str | None:
    """``model.kind`` of a raw tokenizer section (a preset's or a run's stored one), the last
    ``model.kind=...`` override winning; None when neither names it (the continuous default)."""
    model = raw.get("model")
    kind = model.get("kind") if isinstance(model, dict) else None
    for item in overrides:
        key, _, value = item.partition("=")
        if key.strip() == "model.kind":
            kind = value.strip()
    return kind


def load_tokenizer_config(
    preset: str | None = None, overrides: list[str] | None = None
) -> TokenizerTrainConfig:
    """The training config of ``sampo train-tokenizer``: ``VQTokenizerTrainConfig`` when
    ``model.kind`` is ``vq``, else ``TokenizerTrainConfig`` (``model.kind=continuous`` is
    accepted and means the default); otherwise as :func:`sampo.tokenizer.config.
    load_tokenizer_config` (the preset's ``tokenizer`` section, then the overrides)."""
    overrides = list(overrides or [])
    raw = read_preset(preset, section="tokenizer") if preset else {}
    kind = model_kind(raw, overrides)
    if kind is not None and kind not in KINDS:
        raise ConfigError(f"tokenizer.model.kind: must be one of {'|'.join(KINDS)}, got {kind!r}")
    if kind == "vq":
        return _load_base(preset, overrides, cls=VQTokenizerTrainConfig)
    if kind is None:
        return _load_base(preset, overrides)
    # continuous, named explicitly: the key is not part of TokenizerConfig
    rest = [o for o in overrides if o.partition("=")[0].strip() != "model.kind"]
    if not isinstance(raw.get("model"), dict) or "kind" not in raw["model"]:
        return _load_base(preset, rest)
    check_moved_keys(raw, f"preset {preset!r}")
    base = {**raw, "model": {k: v for k, v in raw["model"].items() if k != "kind"}}
    return load_config(TokenizerTrainConfig, overrides=rest, base=base)
