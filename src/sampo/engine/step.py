"""One optimiser step of the engine.

1. ``grad_accum`` micro-batches go through the wrapped objective (its ``forward`` under the
   engine's bf16 autocast, or fp32) and back-propagate; under DDP the gradients are all-reduced
   during the backward pass of the last micro-batch (the others run under ``no_sync``), so after
   it every rank holds the gradients averaged over ranks and micro-batches.
2. One reduction gives every rank the mean loss and terms, whether any rank's loss was NaN/inf,
   whether any rank was asked to stop, and the main process's wall time (for the time budget).
3. The NaN guard: a step with a non-finite loss on any rank (or a non-finite gradient norm) is
   skipped on every rank (no update); ``max_nonfinite`` of them in a row stop the run with
   NonFiniteLossError. Else the gradients are clipped (the norm is the same on every rank),
   AdamW and the warm-up + cosine schedule step, and the EMA weights follow.
"""

from __future__ import annotations

import contextlib
import math
import warnings
from dataclasses import replace
from typing import TYPE_CHECKING, Any

import torch
from accelerate.utils import send_to_device

from sampo.core.precision import autocast
from sampo.engine.data import BatchStream
from sampo.engine.fsdp import full_tensor
from sampo.engine.state import NonFiniteLossError, StepState

if TYPE_CHECKING:
    from sampo.engine.trainer import Trainer


def _scalar_loss(loss: Any) -> torch.Tensor:
    if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
        raise TypeError(f"the objective must return (scalar loss tensor, dict); got {type(loss)}")
    if not loss.requires_grad:
        raise ValueError(
            "the objective returned a loss that does not require grad (nothing to train)"
        )
    return loss.reshape(()).float()


def forward_backward(tr: Trainer, stream: BatchStream, base: StepState) -> tuple[list, dict]:
    """The micro-batches of one step: their losses (detached) and summed loss terms."""
    losses: list[torch.Tensor] = []
    terms: dict[str, torch.Tensor] = {}
    accum = tr.cfg.grad_accum
    for micro in range(accum):
        batch = send_to_device(stream.next(), tr.device, non_blocking=True)
        state = replace(base, micro_step=micro, epoch=stream.epoch)
        last = micro == accum - 1
        sync = contextlib.nullcontext() if last else tr.accelerator.no_sync(tr.wrapped)
        with sync:
            with autocast(tr.precision, tr.device):
                loss, parts = tr.wrapped(batch, state)
            loss = _scalar_loss(loss)
            tr.accelerator.backward(loss / accum)
        losses.append(loss.detach())
        for k, v in (parts or {}).items():
            v = v.detach() if isinstance(v, torch.Tensor) else v
            v = torch.as_tensor(v, dtype=torch.float32, device=tr.device).reshape(())
            terms[k] = terms[k] + v if k in terms else v
    return losses, terms


def train_step(tr: Trainer, stream: BatchStream) -> tuple[dict[str, float] | None, bool]:
    """One optimiser step. Returns (its record, or None if skipped as non-finite; stop?)."""
    cfg = tr.cfg
    schedule = tr.schedule_fn(tr.step) if tr.schedule_fn else None
    schedule_log = schedule.as_log() if hasattr(schedule, "as_log") else {}
    tr.schedule_keys.update(schedule_log)
    lr = float(tr.scheduler.get_last_lr()[0])
    base = StepState(
        step=tr.step,
        total_steps=cfg.steps,
        epoch=stream.epoch,
        micro_step=0,
        lr=lr,
        precision=tr.precision,
        device=tr.device,
        rank=tr.rank,
        world_size=tr.world_size,
        schedule=schedule,
    )
    t0 = tr.budget.clock()
    tr.wrapped.train()
    losses, terms = forward_backward(tr, stream, base)

    # one reduction for: mean loss, non-finite flag, stop flag, the main process's wall time
    loss_mean = torch.stack(losses).mean()
    bad = (~torch.isfinite(loss_mean)).float()
    stop = torch.tensor(float(tr.stop_reason is not None), device=tr.device)
    elapsed = torch.tensor(tr.budget.now() if tr.is_main else 0.0, device=tr.device)
    keys = sorted(terms)
    head = [loss_mean, bad, stop, elapsed, *[terms[k] / cfg.grad_accum for k in keys]]
    vals = tr.accelerator.reduce(torch.stack(head).float(), reduction="sum").tolist()
    tr.budget.shared = vals[3]
    n = tr.world_size
    record = {"loss": vals[0] / n, **{k: v / n for k, v in zip(keys, vals[4:])}}
    record.update(lr=lr, epoch=float(stream.epoch), **schedule_log)
    stop_now = vals[2] > 0
    grad_norm = float("nan")
    if vals[1] == 0:  # every rank's loss is finite: clip (the norm is the same everywhere)
        params = [p for g in tr.optimizer.param_groups for p in g["params"]]
        max_norm = cfg.grad_clip if cfg.grad_clip > 0 else float("inf")
        grad_norm = float(tr.accelerator.clip_grad_norm_(params, max_norm))
    record["grad_norm"] = grad_norm
    if not (math.isfinite(record["loss"]) and math.isfinite(grad_norm)):
        tr.optimizer.zero_grad(set_to_none=True)
        tr.nonfinite_streak += 1
        tr.nonfinite_total += 1
        _on_nonfinite(tr, record)
        return None, stop_now
    tr.optimizer.step()
    tr.scheduler.step()  # the next update's LR, at budget.position(step + 1)
    tr.optimizer.zero_grad(set_to_none=True)
    if tr.ema is not None:
        if tr.sharded:  # every rank gathers each parameter in turn
            tr.ema.update(tr.model, full=full_tensor)
        else:
            tr.ema.update()
    tr.step += 1
    tr.nonfinite_streak = 0
    if tr.budget.active:
        record["progress"] = tr.budget.progress(tr.step)
    record["step_time"] = tr.budget.clock() - t0
    tr.train_time += record["step_time"]
    return record, stop_now


def _on_nonfinite(tr: Trainer, record: dict[str, float]) -> None:
    tr.logger.log(tr.step + 1, record, kind="nonfinite")
    if tr.is_main:
        warnings.warn(
            f"step {tr.step + 1}: non-finite loss {record['loss']} / grad norm "
            f"{record['grad_norm']}: update skipped ({tr.nonfinite_streak} in a row, "
            f"the run stops at {tr.cfg.max_nonfinite})",
            RuntimeWarning,
            stacklevel=4,
        )
    if tr.nonfinite_streak >= tr.cfg.max_nonfinite:
        raise NonFiniteLossError(
            f"{tr.run_dir}: {tr.nonfinite_streak} consecutive non-finite steps "
            f"(loss {record['loss']}, grad norm {record['grad_norm']}) after step {tr.step}; "
            f"training stopped. The last good checkpoint is the newest under "
            f"{tr.run_dir / 'checkpoints'}; lower lr or grad_clip, or check the data."
        )
