"""A trainer's state to and from a checkpoint directory (its files: ``checkpoint``).

Saving is collective: every rank contributes its RNG state (and, under FSDP, its shards of the
weights and optimiser state); the main process writes. Restoring reads the optimiser, scheduler,
EMA, this rank's RNG streams, the counters and the data position; the weights themselves are
loaded into the model before Accelerate wraps it. Together they make a resumed run reproduce the
uninterrupted one exactly (fp32, same number of processes).
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import TYPE_CHECKING

from sampo.engine import checkpoint as ckpt
from sampo.engine import fsdp
from sampo.engine.data import BatchStream
from sampo.engine.parallel import gather_objects

if TYPE_CHECKING:
    from sampo.engine.trainer import Trainer


def save(tr: Trainer, target: Path, stream: BatchStream) -> None:
    """Collective: every rank calls it; the main process writes ``target``."""
    rngs = gather_objects(ckpt.capture_rng())
    if tr.sharded:
        optimizer_state = fsdp.gather_optimizer_state(tr.wrapped, tr.optimizer)
        tr.refresh_plain_copy()
    else:
        optimizer_state = tr.optimizer.state_dict() if tr.is_main else {}
    if tr.is_main:
        state = {
            "step": tr.step,
            "epoch": stream.epoch,
            "samples_in_epoch": stream.samples_in_epoch,
            "world_size": tr.world_size,
            "global_batch": tr.global_batch,
            "distributed": tr.cfg.distributed,
            "nonfinite_streak": tr.nonfinite_streak,
            "nonfinite_total": tr.nonfinite_total,
            "train_time_s": tr.train_time,
            "wall_time_s": tr.budget.now(),
            "precision": tr.precision,
        }
        opt = {
            "optimizer": optimizer_state,
            "scheduler": tr.scheduler.state_dict(),
            "ema_updates": tr.ema.num_updates if tr.ema is not None else 0,
        }
        ema_model = tr.ema.model if tr.ema is not None else None
        ckpt.write_checkpoint(target, tr.weights_module(), opt, rngs, state, ema_model)
        if target.parent == tr.run_dir / "checkpoints":
            ckpt.prune_checkpoints(target.parent, tr.cfg.keep_last)
    tr.last_saved_step = tr.step
    tr.accelerator.wait_for_everyone()


def check_group_rates(path: Path, saved: dict, optimizer) -> None:
    """Refuse a resume whose optimiser groups differ from the saved ones in number or in their
    relative rates (``build_adamw``'s ``lr_scales``, e.g. a changed ``model.head_lr_scale``):
    loading would fail, or silently bring back the saved rates."""
    groups = saved.get("param_groups") if isinstance(saved, dict) else None
    if not groups or not all(isinstance(g, dict) and "initial_lr" in g for g in groups):
        return  # a layout without per-group rates: nothing to compare here
    now = optimizer.param_groups
    if len(groups) != len(now):
        raise ValueError(
            f"{path / 'optimizer.pt'}: does not fit this model: the run's optimiser has "
            f"{len(groups)} parameter groups, this configuration {len(now)}: resume with the "
            "run's learning-rate scales (a world model run begun before model.head_lr_scale "
            "existed: model.head_lr_scale=1)"
        )
    old = [g["initial_lr"] / groups[0]["initial_lr"] for g in groups]
    new = [g["initial_lr"] / now[0]["initial_lr"] for g in now]
    if any(abs(a - b) > 1e-6 * max(abs(a), abs(b)) for a, b in zip(old, new)):
        raise ValueError(
            f"{path / 'optimizer.pt'}: the run's optimiser groups train at rates "
            f"{[round(r, 6) for r in old]} of the base rate, this configuration at "
            f"{[round(r, 6) for r in new]}: resume with the run's learning-rate scales (e.g. "
            "its model.head_lr_scale), or start a new run"
        )


def restore(tr: Trainer, path: Path, stream: BatchStream) -> None:
    """Optimiser, scheduler, EMA, RNG and data position (the weights are loaded earlier)."""
    state = ckpt.read_state(path)
    saved_as = state.get("distributed", "ddp")
    if saved_as != tr.cfg.distributed:
        raise ValueError(
            f"{path / 'state.json'}: saved with train.distributed={saved_as}, resumed with "
            f"{tr.cfg.distributed}: the optimiser state is stored differently; resume with "
            f"train.distributed={saved_as}"
        )
    opt = ckpt.load_torch(path, "optimizer.pt")
    check_group_rates(path, opt["optimizer"], tr.optimizer)
    try:
        if tr.sharded:
            fsdp.load_optimizer_state(tr.wrapped, tr.optimizer, opt["optimizer"])
        else:
            tr.optimizer.load_state_dict(opt["optimizer"])
        tr.scheduler.load_state_dict(opt["scheduler"])
    except (ValueError, KeyError, RuntimeError) as exc:
        raise ValueError(f"{path / 'optimizer.pt'}: does not fit this model: {exc}") from exc
    if tr.ema is not None:
        if (path / "ema.safetensors").exists():
            ckpt.load_weights(tr.ema.model, path, ema=True)
            tr.ema.num_updates = int(opt.get("ema_updates", 0))
        else:
            warnings.warn(f"{path}: no EMA weights; EMA restarts from the model", stacklevel=3)
    rngs = ckpt.load_torch(path, "rng.pt")
    if len(rngs) == tr.world_size:
        ckpt.restore_rng(rngs[tr.rank])
    else:
        warnings.warn(
            f"{path}: saved by {len(rngs)} process(es), resumed on {tr.world_size}: the "
            "RNG streams are reseeded (the run continues, but not bit-exactly)",
            RuntimeWarning,
            stacklevel=3,
        )
        ckpt.seed_everything(tr.cfg.seed + 1_000_003 * int(state["step"]) + tr.rank)
    tr.step = int(state["step"])
    tr.nonfinite_streak = int(state.get("nonfinite_streak", 0))
    tr.nonfinite_total = int(state.get("nonfinite_total", 0))
    tr.train_time = float(state.get("train_time_s", 0.0))
    tr.budget.wall_time = float(state.get("wall_time_s", tr.train_time))
    stream.seek(int(state["epoch"]), int(state["samples_in_epoch"]))
    tr.last_saved_step = tr.step
