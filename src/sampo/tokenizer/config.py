"""Typed configs of the continuous pyramidal tokenizer (paper section III-B) and its training.

``TokenizerConfig`` is the architecture; it is stored with the weights by ``save_pretrained``.
``TokenizerTrainConfig`` is one training run: a ``TokenizerConfig`` under ``model``, the generic
engine's ``TrainConfig`` under ``train`` (the same keys as the world model's ``sampo train``:
``train.steps``, ``train.lr``, ``train.time_budget_minutes``, ...; the tokenizer's defaults are
``default_train``), and the tokenizer's own loss weights and measurement sizes. Shipped presets
put it under a top-level ``tokenizer:`` key; ``load_tokenizer_config(preset, overrides)`` reads
it (so does ``load_config(..., section="tokenizer")`` on a run's ``config.yaml``) and refuses the
keys that used to sit at the top level (``steps=``, ``lr=``, ...) with their new name.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sampo.core.config import ConfigError, load_config, read_preset
from sampo.engine.config import TrainConfig
from sampo.tokenizer.pyramid import check_scales


@dataclass
class TokenizerConfig:
    """Architecture of E / D: a frame ``(3, H, W)`` <-> a base latent f^0 ``(C, H/d, W/d)``."""

    image_size: int = 64  # frames are square, image_size x image_size
    latent_channels: int = 8  # C of f^0 and of every pyramid scale
    downsample: int = 8  # d: f^0 is (image_size / d) on a side; a power of two >= 2
    # Width of each internal resolution level, finest first: level l works at H / 2^(l+1). The
    # first level is reached by a space-to-depth stem, so no layer but the light decoder head
    # runs at full resolution. len(channels) == log2(downsample).
    channels: list[int] = field(default_factory=lambda: [48, 96, 128])
    enc_blocks: list[int] = field(default_factory=lambda: [1, 2, 2])  # residual blocks per level
    dec_blocks: list[int] = field(default_factory=lambda: [1, 2, 3])
    head_channels: int = 16  # width of the full-resolution decoder head (0: no head)
    norm_groups: int = 8  # GroupNorm groups inside residual blocks (0: no normalisation)
    scales: list[int] = field(default_factory=lambda: [1, 2, 4, 8])  # pyramid sides, coarsest first
    kl_weight: float = 1e-6  # weight of the diagonal-Gaussian KL regulariser on f^0

    @property
    def latent_size(self) -> int:
        return self.image_size // self.downsample

    def validate(self) -> None:
        d = self.downsample
        if d < 2 or d & (d - 1):
            raise ConfigError(f"model.downsample: must be a power of two >= 2, got {d}")
        if self.image_size <= 0 or self.image_size % d:
            raise ConfigError(
                f"model.image_size: {self.image_size} must be a positive multiple of downsample {d}"
            )
        levels = d.bit_length() - 1
        for name in ("channels", "enc_blocks", "dec_blocks"):
            value = getattr(self, name)
            if len(value) != levels:
                raise ConfigError(
                    f"model.{name}: needs one entry per resolution level "
                    f"(log2(downsample) = {levels}), got {list(value)}; e.g. "
                    f"{(list(value) + [list(value)[-1]] * levels)[:levels] if len(value) else '?'}"
                )
        if any(c <= 0 for c in self.channels):
            raise ConfigError(f"model.channels: must be positive, got {list(self.channels)}")
        if any(b < 0 for b in (*self.enc_blocks, *self.dec_blocks)):
            raise ConfigError("model.enc_blocks / dec_blocks: must be >= 0")
        if self.norm_groups < 0 or (
            self.norm_groups and any(c % self.norm_groups for c in self.channels)
        ):
            raise ConfigError(
                f"model.norm_groups: {self.norm_groups} must divide every width in "
                f"channels {list(self.channels)}"
            )
        if self.latent_channels <= 0 or self.head_channels < 0:
            raise ConfigError("model.latent_channels must be > 0 and head_channels >= 0")
        if self.kl_weight < 0:
            raise ConfigError(f"model.kl_weight: must be >= 0, got {self.kl_weight}")
        try:
            check_scales(self.scales, base_size=self.latent_size)
        except ValueError as exc:
            side = self.latent_size
            doubling = [2**k for k in range(side.bit_length()) if 2**k <= side]
            hint = f" (e.g. {doubling})" if doubling[-1] == side else ""
            raise ConfigError(f"model.scales: {exc}{hint}") from None


def default_train() -> TrainConfig:
    """The engine settings of a tokenizer run: one cycle of 6000 updates of 32 frames, peak lr
    2e-3, warm-up over 5 % of the steps, cosine to 1 % of the peak, AdamW betas (0.9, 0.99)
    without weight decay, bf16 where the hardware supports it, no EMA."""
    return TrainConfig(
        steps=6000,
        batch_size=32,
        lr=2e-3,
        betas=[0.9, 0.99],
        weight_decay=0.0,
        warmup_steps=0,
        warmup_frac=0.05,
        min_lr_ratio=0.01,
        grad_clip=1.0,
        ckpt_every=1000,
        keep_last=2,
        log_every=50,
        eval_every=1000,  # held-out PSNR / SSIM every this many steps (0: only at the end)
    )


@dataclass
class TokenizerTrainConfig:
    """One tokenizer training run on an episode store: the architecture (``model``), the engine's
    settings (``train``, the same keys as ``sampo train``'s), and the tokenizer's objective and
    measurements."""

    model: TokenizerConfig = field(default_factory=TokenizerConfig)
    train: TrainConfig = field(default_factory=default_train)
    l1_weight: float = 1.0
    mse_weight: float = 1.0
    edge_weight: float = 4.0  # extra per-pixel loss weight on edges (small objects, contours)
    # extra per-pixel weight where a frame differs from the static background (the per-pixel
    # median of training frames): the moving agent and objects, often a few pixels each
    foreground_weight: float = 0.0
    # LPIPS-alex term, used when its weights are installed (`sampo setup-metrics`), else off with
    # a note; it costs about 10 % of the steps per minute on a 2-core CPU
    lpips_weight: float = 0.1
    eval_frames: int = 512  # held-out frames used for each periodic evaluation
    stats_frames: int = 2048  # training frames used for the latent normalisation statistics
    device: str = "auto"  # auto (a GPU if there is one) | cpu | cuda | cuda:N

    def validate(self) -> None:
        self.model.validate()
        self.train.validate()
        for name in ("l1_weight", "mse_weight", "edge_weight", "foreground_weight", "lpips_weight"):
            if getattr(self, name) < 0:
                raise ConfigError(f"{name}: must be >= 0")
        if self.l1_weight == 0 and self.mse_weight == 0:
            raise ConfigError("l1_weight and mse_weight cannot both be 0")
        if self.eval_frames <= 0 or self.stats_frames <= 0:
            raise ConfigError("eval_frames and stats_frames must be positive")


# Keys of the tokenizer section before it nested the engine's TrainConfig, and where they went.
MOVED = {
    **{
        k: f"train.{k}"
        for k in (
            "steps",
            "batch_size",
            "lr",
            "warmup_frac",
            "min_lr_ratio",
            "betas",
            "weight_decay",
            "grad_clip",
            "eval_every",
            "keep_last",
            "log_every",
            "tensorboard",
            "time_budget_minutes",
            "seed",
            "num_threads",
        )
    },  # fmt: skip
    "checkpoint_every": "train.ckpt_every",
    "bf16": "train.precision",
}


def _moved_hint(key: str, value: str | None = None) -> str:
    new = MOVED[key]
    if key == "bf16":
        return f"{new}=auto (bf16 where supported) or {new}=fp32"
    return f"{new}={value}" if value is not None else new


def check_moved_keys(section: dict[str, Any], origin: str) -> None:
    """Refuse the old top-level training keys of a tokenizer section, naming the new key."""
    for key in section:
        if key in MOVED:
            raise ConfigError(
                f"{origin}: tokenizer key {key!r} is now {_moved_hint(key)!r} (the engine's "
                "settings are under train.*, as for sampo train)"
            )


def load_tokenizer_config(
    preset: str | None = None,
    overrides: list[str] | None = None,
    cls: type[TokenizerTrainConfig] = TokenizerTrainConfig,
) -> TokenizerTrainConfig:
    """The ``tokenizer`` section of a preset, then ``key=value`` overrides (``train.steps=500``,
    ``model.channels=[48,96,128]``, ``lpips_weight=0``); the keys that moved under ``train.``
    are refused with the new name. ``cls``: the config class (the VQ tokenizer's subclass, see
    ``sampo.tokenizer.vq_config.load_tokenizer_config``, which picks it from ``model.kind``)."""
    if preset:
        check_moved_keys(read_preset(preset, section="tokenizer"), f"preset {preset!r}")
    for item in overrides or []:
        key, _, value = item.partition("=")
        if key in MOVED:
            raise ConfigError(
                f"override {item!r}: the tokenizer's training settings are under train.* now; "
                f"use {_moved_hint(key, value)!r}"
            )
    return load_config(
        cls, preset=preset, overrides=overrides,
        section="tokenizer" if preset else None,
    )  # fmt: skip


def migrate_stored(section: dict[str, Any]) -> dict[str, Any]:
    """A ``tokenizer`` section of an older run's ``config.yaml`` in the current shape (the moved
    keys under ``train``), so that a run of the same settings is recognised and resumed."""
    if not any(k in MOVED for k in section):
        return section
    out = {k: v for k, v in section.items() if k not in MOVED}
    train = dict(out.get("train") or {})
    for key, new in MOVED.items():
        if key in section:
            value = section[key]
            if key == "bf16":
                value = "auto" if value else "fp32"
            train[new.removeprefix("train.")] = value
    if "warmup_frac" in section:
        train.setdefault("warmup_steps", 0)
    out["train"] = train
    return out
