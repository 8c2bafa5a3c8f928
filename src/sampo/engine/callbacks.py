"""Evaluation and sampling during a run: on the main process only, in eval mode, without
gradients, under the run's autocast and an RNG of their own (seeded by the step), so that they
never change what the training steps compute; the other ranks wait at a barrier.

They see ``Trainer.eval_model()``: the EMA weights if on, else the training weights (under FSDP,
a plain copy refreshed from the gathered shards first).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import torch

from sampo.core.precision import autocast
from sampo.engine import checkpoint as ckpt

if TYPE_CHECKING:
    from sampo.engine.trainer import Trainer


def run_callback(tr: Trainer, fn: Callable[[], Any], step: int) -> Any:
    """Main process only, eval mode, no grad, isolated RNG; the others wait."""
    if tr.sharded and tr.ema is None:
        tr.refresh_plain_copy()  # collective
    out = None
    if tr.is_main:
        model = tr.eval_model()
        was_training = model.training
        model.eval()
        try:
            rng = ckpt.isolated_rng(tr.cfg.seed + step)
            with rng, torch.no_grad(), autocast(tr.precision, tr.device):
                out = fn()
        finally:
            model.train(was_training)
    tr.accelerator.wait_for_everyone()
    return out


def evaluate(tr: Trainer, step: int) -> dict[str, float]:
    if tr.eval_fn is None:
        return {}
    eval_fn = tr.eval_fn
    metrics = run_callback(tr, lambda: eval_fn(tr.eval_model(), step), step) or {}
    metrics = {k: float(v) for k, v in metrics.items()}
    if metrics:  # an eval_fn may return {} to skip a step
        tr.logger.log(step, metrics, kind="eval")
    return metrics


def sample(tr: Trainer, step: int) -> None:
    if tr.sample_fn is None:
        return
    out_dir = tr.run_dir / "samples" / ckpt.step_dir_name(step)
    if tr.is_main:
        out_dir.mkdir(parents=True, exist_ok=True)
    sample_fn = tr.sample_fn
    run_callback(tr, lambda: sample_fn(tr.eval_model(), step, out_dir), step)
