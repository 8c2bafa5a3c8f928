"""Typed configs of the continuous pyramidal tokenizer (paper section III-B) and its training.

``TokenizerConfig`` is the architecture; it is stored with the weights by ``save_pretrained``.
``TokenizerTrainConfig`` is one training run: it holds a ``TokenizerConfig`` under ``model`` plus
the optimisation schedule, which runs in the generic engine (``sampo.engine``; the mapping onto
its ``TrainConfig`` is ``sampo.tokenizer.train.train_config``). Shipped presets put both under a
top-level ``tokenizer:`` key, so that ``load_config(TokenizerTrainConfig, preset="pusht-quick",
section="tokenizer")`` and the same call on a combined preset file read the same keys (so does the
``tokenizer`` section of a run's ``config.yaml``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sampo.core.config import ConfigError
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
            raise ConfigError(f"tokenizer.downsample: must be a power of two >= 2, got {d}")
        if self.image_size <= 0 or self.image_size % d:
            raise ConfigError(
                f"tokenizer.image_size: {self.image_size} must be a positive multiple of "
                f"downsample {d}"
            )
        levels = d.bit_length() - 1
        for name in ("channels", "enc_blocks", "dec_blocks"):
            value = getattr(self, name)
            if len(value) != levels:
                raise ConfigError(
                    f"tokenizer.{name}: needs one entry per resolution level "
                    f"(log2(downsample) = {levels}), got {list(value)}"
                )
        if any(c <= 0 for c in self.channels):
            raise ConfigError(f"tokenizer.channels: must be positive, got {list(self.channels)}")
        if any(b < 0 for b in (*self.enc_blocks, *self.dec_blocks)):
            raise ConfigError("tokenizer.enc_blocks / dec_blocks: must be >= 0")
        if self.norm_groups < 0 or (
            self.norm_groups and any(c % self.norm_groups for c in self.channels)
        ):
            raise ConfigError(
                f"tokenizer.norm_groups: {self.norm_groups} must divide every width in "
                f"channels {list(self.channels)}"
            )
        if self.latent_channels <= 0 or self.head_channels < 0:
            raise ConfigError("tokenizer.latent_channels must be > 0 and head_channels >= 0")
        if self.kl_weight < 0:
            raise ConfigError(f"tokenizer.kl_weight: must be >= 0, got {self.kl_weight}")
        try:
            check_scales(self.scales, base_size=self.latent_size)
        except ValueError as exc:
            raise ConfigError(f"tokenizer.scales: {exc}") from None


@dataclass
class TokenizerTrainConfig:
    """One tokenizer training run on an episode store."""

    model: TokenizerConfig = field(default_factory=TokenizerConfig)
    steps: int = 6000
    batch_size: int = 32
    lr: float = 2e-3  # peak learning rate of the one-cycle schedule
    warmup_frac: float = 0.05  # fraction of steps of linear warm-up, then cosine decay
    min_lr_ratio: float = 0.01  # the cosine ends at lr * min_lr_ratio
    betas: list[float] = field(default_factory=lambda: [0.9, 0.99])  # AdamW
    weight_decay: float = 0.0  # AdamW, on weight matrices and kernels only
    grad_clip: float = 1.0  # max global gradient norm (0: no clipping)
    l1_weight: float = 1.0
    mse_weight: float = 1.0
    edge_weight: float = 4.0  # extra per-pixel loss weight on edges (small objects, contours)
    # extra per-pixel weight where a frame differs from the static background (the per-pixel
    # median of training frames): the moving agent and objects, often a few pixels each
    foreground_weight: float = 0.0
    # LPIPS-alex term, used when its weights are installed (`sampo setup-metrics`), else off with
    # a note; it costs about 10 % of the steps per minute on a 2-core CPU
    lpips_weight: float = 0.1
    bf16: bool = True  # bf16 autocast where the CPU / GPU supports it
    eval_every: int = 1000  # held-out PSNR / SSIM every this many steps (0: only at the end)
    eval_frames: int = 512  # held-out frames used for each periodic evaluation
    checkpoint_every: int = 1000  # steps between checkpoints (0: only when stopped and at the end)
    keep_last: int = 2  # step checkpoints kept
    log_every: int = 50  # steps per record of log.jsonl (means over the steps since the last one)
    tensorboard: bool = True  # also write the logged scalars to OUT/tensorboard
    # Wall-clock budget of the optimisation (0: none). The one-cycle schedule then advances by
    # max(step / steps, elapsed / budget), so a slow or shared machine still completes the LR
    # decay and stops within the budget (with fewer steps); runs that fit are unaffected.
    # (The engine's TrainConfig.time_budget_minutes; elapsed counts periodic evaluations too.)
    time_budget_minutes: float = 0.0
    stats_frames: int = 2048  # training frames used for the latent normalisation statistics
    seed: int = 0
    device: str = "auto"  # auto (a GPU if there is one) | cpu | cuda | cuda:N
    # torch intra-op threads on CPU (0: torch's default, one per core). On a CPU shared with
    # other busy processes, 1 can be several times faster than 2: threads wait at every barrier
    # for a sibling that the scheduler has preempted.
    num_threads: int = 0

    def validate(self) -> None:
        self.model.validate()
        if self.steps <= 0 or self.batch_size <= 0:
            raise ConfigError("tokenizer.steps and tokenizer.batch_size must be positive")
        if self.lr <= 0:
            raise ConfigError(f"tokenizer.lr: must be positive, got {self.lr}")
        if not 0 <= self.warmup_frac < 1:
            raise ConfigError(f"tokenizer.warmup_frac: must be in [0, 1), got {self.warmup_frac}")
        if not 0 <= self.min_lr_ratio <= 1:
            raise ConfigError(f"tokenizer.min_lr_ratio: must be in [0, 1], got {self.min_lr_ratio}")
        if len(self.betas) != 2 or not all(0 <= b < 1 for b in self.betas):
            raise ConfigError(f"tokenizer.betas: need two values in [0, 1), got {list(self.betas)}")
        for name in (
            "l1_weight",
            "mse_weight",
            "edge_weight",
            "foreground_weight",
            "lpips_weight",
            "weight_decay",
        ):
            if getattr(self, name) < 0:
                raise ConfigError(f"tokenizer.{name}: must be >= 0")
        if self.l1_weight == 0 and self.mse_weight == 0:
            raise ConfigError("tokenizer.l1_weight and mse_weight cannot both be 0")
        if self.eval_every < 0 or self.checkpoint_every < 0 or self.time_budget_minutes < 0:
            raise ConfigError(
                "tokenizer.eval_every, checkpoint_every, time_budget_minutes must be >= 0"
            )
        if self.eval_frames <= 0 or self.stats_frames <= 0:
            raise ConfigError("tokenizer.eval_frames and stats_frames must be positive")
        if self.keep_last < 1 or self.log_every < 1:
            raise ConfigError("tokenizer.keep_last and log_every must be >= 1")
