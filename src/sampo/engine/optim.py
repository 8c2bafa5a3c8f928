"""AdamW with the paper's settings and its warm-up + cosine learning-rate schedule.

Weight decay applies to weight matrices and kernels (tensors with >= 2 dimensions); biases, norm
gains and other vectors are not decayed. Frozen parameters (``requires_grad=False``, e.g. a
frozen tokenizer inside the world model) are left out of the optimiser. ``lr_scales`` gives a
module (a parameter-name prefix such as ``"heads."``) its own learning rate, ``scale * lr``,
under the same schedule (ours; the world model's task heads use it, see ``head_lr_scale``).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import torch
from torch import nn
from torch.optim.lr_scheduler import LambdaLR

from sampo.engine.config import TrainConfig


def lr_factor(step: float, warmup_steps: int, total_steps: int, min_ratio: float = 0.0) -> float:
    """Multiplier of the base learning rate for the update with 0-based index ``step``.

    Linear warm-up ``(step + 1) / warmup_steps`` (the first update already moves), then a cosine
    from 1 down to ``min_ratio`` at ``total_steps``. ``step`` may be fractional (a schedule
    position that runs ahead of the update count under a time budget).
    """
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, max(0.0, (step - warmup_steps) / span))
    return min_ratio + (1.0 - min_ratio) * 0.5 * (1.0 + math.cos(math.pi * progress))


def build_adamw(
    model: nn.Module, cfg: TrainConfig, lr_scales: Mapping[str, float] | None = None
) -> torch.optim.Optimizer:
    scales = dict(lr_scales or {})
    for prefix, scale in scales.items():
        if not (math.isfinite(scale) and scale > 0):
            raise ValueError(f"learning-rate scale of {prefix!r} must be > 0, got {scale}")
    buckets: dict[tuple[float, bool], list[nn.Parameter]] = {}
    for name, p in model.named_parameters():
        if p.requires_grad:
            match = max((k for k in scales if name.startswith(k)), key=len, default=None)
            scale = 1.0 if match is None else scales[match]  # the longest prefix wins
            buckets.setdefault((scale, p.dim() >= 2), []).append(p)
    if not buckets:
        raise ValueError("the model has no trainable parameters (all have requires_grad=False)")
    # the default-rate groups first (decayed, then not): the layout of runs without scales
    order = sorted(buckets, key=lambda key: (key[0] != 1.0, not key[1]))
    groups = [
        {"params": buckets[key], "lr": cfg.lr * key[0],
         "weight_decay": cfg.weight_decay if key[1] else 0.0}
        for key in order
    ]  # fmt: skip
    return torch.optim.AdamW(groups, lr=cfg.lr, betas=(cfg.betas[0], cfg.betas[1]))


def build_scheduler(
    optimizer: torch.optim.Optimizer,
    cfg: TrainConfig,
    position: Callable[[int], float] | None = None,
) -> LambdaLR:
    """LambdaLR whose factor at update i is ``lr_factor(position(i), warmup, steps, min_ratio)``.

    ``position`` maps the update index to the (possibly fractional) schedule position; by default
    it is the index itself. The trainer passes one that runs ahead of the index under a time
    budget (``TrainConfig.time_budget_minutes``).
    """

    def factor(i: int) -> float:
        at = position(i) if position is not None else i
        return lr_factor(at, cfg.warmup_updates, cfg.steps, cfg.min_lr_ratio)

    return LambdaLR(optimizer, lr_lambda=factor)
