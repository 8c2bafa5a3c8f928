"""The configuration of a training run, shared by the world model and the tokenizer.

Defaults are the paper's (Sec. IV, implementation details): AdamW, lr 1e-4, betas (0.9, 0.999),
weight decay 0.01, 5k-step linear warm-up then cosine decay, bfloat16 mixed precision.
``batch_size`` is per process and per micro-batch: one optimiser step sees
``batch_size * grad_accum * world_size`` clips.

``time_budget_minutes`` makes the schedule finish inside a wall-clock budget: the position of the
learning-rate schedule becomes ``max(step / steps, elapsed / budget)`` (elapsed: wall-clock time of
the training loop, summed over resumed invocations, checkpoints and periodic evaluations
included), and the run completes when that reaches 1, after ``steps`` updates or fewer on a slow
machine. Runs that fit in the budget are unaffected. A run under a budget depends on the speed of
the machine, so it is not reproducible step for step; exact-resume runs use budget 0 (off).
``max_minutes`` is different: it interrupts one invocation (as SIGINT does); the next resumes.

``warmup_frac`` (> 0) gives the warm-up as a fraction of ``steps`` (``round(warmup_frac * steps)``
updates) instead of ``warmup_steps``, so that it scales with ``steps`` (the tokenizer's one-cycle
schedule); set one of the two.

``num_threads``: torch intra-op threads on a CPU. 0 leaves torch's default, except under a time
budget, where the engine times a few steps at each candidate count and keeps the faster (on a
CPU shared with other busy processes, one thread can be several times faster than two); see
``threads``. A positive value is used as given.

``distributed``: how several processes share the work, through Accelerate. ``ddp`` replicates
the model and averages gradients during the backward pass (DistributedDataParallel); ``fsdp``
shards parameters, gradients and optimiser state across GPUs (FSDP2, for the large presets; only
under a multi-GPU launch). ``find_unused_parameters`` lets DDP handle steps on which some
parameters get no gradient on some ranks (branches of the world model's loss); switch it off
for a model whose every parameter gets a gradient on every step (slightly faster).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sampo.core.config import ConfigError
from sampo.core.precision import PRECISIONS

DISTRIBUTED = ("ddp", "fsdp")


@dataclass
class TrainConfig:
    steps: int = 100_000  # optimiser steps in the whole run
    batch_size: int = 8  # clips per process per micro-batch
    lr: float = 1e-4
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    weight_decay: float = 0.01  # on weight matrices; biases and norm gains are not decayed
    warmup_steps: int = 5000
    warmup_frac: float = 0.0  # > 0: the warm-up is round(warmup_frac * steps) updates instead
    min_lr_ratio: float = 0.0  # cosine decays to lr * min_lr_ratio at `steps`
    grad_clip: float = 1.0  # max global grad norm; 0 = no clipping (the norm is still logged)
    grad_accum: int = 1  # micro-batches per optimiser step
    ema_decay: float = 0.0  # 0 = no EMA; else EMA weights are used for evaluation and samples
    precision: str = "auto"  # auto | bf16 | fp32
    seed: int = 0
    ckpt_every: int = 1000  # steps between checkpoints; 0 = only on signals and at the end
    keep_last: int = 3  # step checkpoints kept (final/ is kept apart)
    log_every: int = 10
    eval_every: int = 0  # 0 = evaluate only at the end
    sample_every: int = 0  # 0 = sample only at the end
    max_nonfinite: int = 5  # consecutive NaN/inf steps before the run stops
    num_workers: int = 0  # DataLoader workers per process
    resume: str = "auto"  # auto (newest valid checkpoint, if any) | none | path/to/checkpoint
    max_minutes: float = 0.0  # wall-clock budget of this invocation; then stop as on SIGINT
    # wall-clock budget of the whole schedule (0: none); the LR decay completes within it, see above
    time_budget_minutes: float = 0.0
    cpu: bool = False  # force CPU even where a GPU is visible
    progress: bool = True  # tqdm bar on the main process
    tensorboard: bool = True
    num_threads: int = 0  # torch CPU threads; 0: default, or the faster count under a time budget
    distributed: str = "ddp"  # ddp | fsdp (multi-GPU): how Accelerate wraps the objective
    find_unused_parameters: bool = True  # DDP: allow parameters without a gradient on a step

    @property
    def warmup_updates(self) -> int:
        """Updates of linear warm-up: ``round(warmup_frac * steps)`` if set, else warmup_steps."""
        if self.warmup_frac > 0:
            return round(self.warmup_frac * self.steps)
        return self.warmup_steps

    @property
    def ema(self) -> bool:
        return self.ema_decay > 0.0

    def validate(self) -> None:
        positive = ("steps", "batch_size", "grad_accum", "keep_last", "log_every", "max_nonfinite")
        for name in positive:
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name}: must be >= 1, got {getattr(self, name)}")
        non_negative = ("warmup_steps", "ckpt_every", "eval_every", "sample_every", "num_workers",
                        "num_threads")  # fmt: skip
        for name in non_negative:
            if getattr(self, name) < 0:
                raise ConfigError(f"train.{name}: must be >= 0, got {getattr(self, name)}")
        if self.warmup_steps > self.steps:
            raise ConfigError(
                f"train.warmup_steps ({self.warmup_steps}) > train.steps ({self.steps}); for a "
                f"short run set train.warmup_steps=0 (or train.warmup_frac=0.1 with it)"
            )
        if not 0.0 <= self.warmup_frac < 1.0:
            raise ConfigError(f"train.warmup_frac: must be in [0, 1), got {self.warmup_frac}")
        if self.warmup_frac > 0 and self.warmup_steps > 0:
            raise ConfigError(
                f"train.warmup_steps ({self.warmup_steps}) and train.warmup_frac "
                f"({self.warmup_frac}) are both set; set the other to 0"
            )
        if self.distributed not in DISTRIBUTED:
            raise ConfigError(
                f"train.distributed: must be one of {'|'.join(DISTRIBUTED)}, "
                f"got {self.distributed!r}"
            )
        if not self.lr > 0:
            raise ConfigError(f"train.lr: must be > 0, got {self.lr}")
        if len(self.betas) != 2 or not all(0.0 <= b < 1.0 for b in self.betas):
            raise ConfigError(f"train.betas: need two values in [0, 1), got {list(self.betas)}")
        if self.weight_decay < 0:
            raise ConfigError(f"train.weight_decay: must be >= 0, got {self.weight_decay}")
        if not 0.0 <= self.min_lr_ratio <= 1.0:
            raise ConfigError(f"train.min_lr_ratio: must be in [0, 1], got {self.min_lr_ratio}")
        if self.grad_clip < 0:
            raise ConfigError(f"train.grad_clip: must be >= 0, got {self.grad_clip}")
        if not 0.0 <= self.ema_decay < 1.0:
            raise ConfigError(f"train.ema_decay: must be in [0, 1), got {self.ema_decay}")
        if self.precision not in PRECISIONS:
            raise ConfigError(
                f"train.precision: must be one of {PRECISIONS}, got {self.precision!r}"
            )
        if self.max_minutes < 0:
            raise ConfigError(f"train.max_minutes: must be >= 0, got {self.max_minutes}")
        if self.time_budget_minutes < 0:
            raise ConfigError(
                f"train.time_budget_minutes: must be >= 0, got {self.time_budget_minutes}"
            )
        if not self.resume:
            raise ConfigError("train.resume: must be 'auto', 'none' or a checkpoint path")
