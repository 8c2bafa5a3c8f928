"""What crosses the boundary of the training engine: the step state an objective receives,
the callback signatures, the result of a run, and the error of a run that diverged."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import torch
from torch import nn

if TYPE_CHECKING:
    from sampo.engine.config import TrainConfig
    from sampo.engine.trainer import Trainer


class NonFiniteLossError(RuntimeError):
    """The loss (or gradient norm) was NaN/inf for ``max_nonfinite`` steps in a row."""


@dataclass(frozen=True)
class StepState:
    """What the objective (``Objective.forward(batch, state)``) knows about the step it computes."""

    step: int  # 0-based index of this optimiser update (= updates completed before it)
    total_steps: int
    epoch: int
    micro_step: int  # index of the micro-batch within gradient accumulation
    lr: float
    precision: str  # 'bf16' or 'fp32': the autocast the forward pass runs under
    device: torch.device
    rank: int
    world_size: int
    # the model's own per-step schedule (``Trainer(schedule_fn=...)``), e.g. the world model's
    # self-forcing values of Sec. III-E; None without one
    schedule: Any = None


# loss_fn(model, batch, state) -> (scalar loss, {term: float or 0-dim tensor}): the function that
# ``objective.LossFunction`` wraps (``Objective.forward(batch, state)`` returns the same). The
# batch is on state.device, the forward pass under autocast; the keys are the same on every rank.
LossFn = Callable[[nn.Module, Any, StepState], tuple[torch.Tensor, dict[str, Any]]]
# eval_fn(model_for_eval, step) -> {metric: float}; main process, eval mode, no grad.
EvalFn = Callable[[nn.Module, int], dict[str, float]]
# sample_fn(model_for_eval, step, out_dir): writes videos etc. into run_dir/samples/step_XXXXXXX.
SampleFn = Callable[[nn.Module, int, Path], None]
# on_step(trainer, step, record) after every completed update, on every rank.
StepHook = Callable[["Trainer", int, dict[str, float]], None]
# schedule_fn(step) -> the model's schedule values for that step (anything; an ``as_log()``
# method, if present, adds its {name: float} to the logged record, averaged over a window).
ScheduleFn = Callable[[int], Any]
OptimizerFn = Callable[[nn.Module, "TrainConfig"], torch.optim.Optimizer]


@dataclass
class TrainResult:
    """Summary of a run; also written to ``run_dir/metrics.json``."""

    status: str  # completed | interrupted (| nonfinite in metrics.json, with the error raised)
    step: int
    run_dir: str
    precision: str
    world_size: int
    global_batch: int
    stop_reason: str | None = None  # SIGINT | SIGTERM | request | time budget
    final_loss: float | None = None
    final_terms: dict[str, float] = field(default_factory=dict)
    eval: dict[str, float] = field(default_factory=dict)
    clips_per_s: float | None = None
    train_time_s: float = 0.0  # seconds inside optimiser steps, all invocations
    # wall-clock seconds of the training loop, all invocations (steps, checkpoints, periodic
    # evaluations): what TrainConfig.time_budget_minutes counts
    wall_time_s: float = 0.0
    time_budget_bound: bool = False  # completed by the time budget, before config.steps updates
    nonfinite_skipped: int = 0
    resumed_from: str | None = None
