"""Setting a run up before its first step (``Trainer.fit``): the resume point, the weights, the
optimiser, scheduler and EMA, the Accelerate wrapping and the data stream.

The main process finds the checkpoint to resume from (``rundir.find_resume``) and tells the
others; its weights are loaded into the model before Accelerate wraps it (a fresh run seeds
every RNG instead, by rank). Under FSDP the main process's weights are broadcast first, and it
keeps a plain copy for evaluation and checkpoints; the EMA follows the unwrapped model. The rest
of the resumed state (optimiser, scheduler, EMA, RNG streams, counters, data position) comes
from ``snapshot.restore``. Last, ``config.yaml``, the run's logger and the CPU thread tuner.
"""

from __future__ import annotations

import copy
from pathlib import Path
from typing import TYPE_CHECKING

from sampo.engine import checkpoint as ckpt
from sampo.engine import fsdp, rundir, snapshot
from sampo.engine.data import BatchStream
from sampo.engine.ema import EMA
from sampo.engine.logger import RunLogger
from sampo.engine.optim import build_scheduler
from sampo.engine.parallel import broadcast_object
from sampo.engine.threads import ThreadTuner, auto_candidates

if TYPE_CHECKING:
    from sampo.engine.trainer import Trainer


def prepare(tr: Trainer) -> tuple[BatchStream, Path | None]:
    """Collective: set ``tr`` up to train; (its data stream, the checkpoint resumed or None)."""
    cfg = tr.cfg
    resume_path = rundir.find_resume(tr.run_dir, cfg.resume) if tr.is_main else None
    found = broadcast_object(str(resume_path) if resume_path else None)
    resume_path = Path(found) if found else None
    tr.objective.to(tr.device)
    if resume_path is not None:
        ckpt.load_weights(tr.model, resume_path)
    else:
        ckpt.seed_everything(cfg.seed + tr.rank)
    if tr.sharded:  # DDP copies rank 0's weights itself, in accelerator.prepare
        fsdp.broadcast_module(tr.objective)
        tr._plain = copy.deepcopy(tr.model) if tr.is_main else None
        tr.ema = EMA(tr.model, cfg.ema_decay) if cfg.ema else None
    optimizer = tr.optimizer_fn(tr.model, cfg)
    tr.scheduler = build_scheduler(optimizer, cfg, tr.budget.position)
    tr.wrapped, tr.optimizer = tr.accelerator.prepare(tr.objective, optimizer)
    if cfg.ema and not tr.sharded:
        tr.ema = EMA(tr.model, cfg.ema_decay)
    stream = BatchStream(
        tr.dataset,
        cfg.batch_size,
        cfg.seed,
        tr.rank,
        tr.world_size,
        cfg.num_workers,
        tr.collate_fn,
        pin_memory=tr.device.type == "cuda",
    )
    if resume_path is not None:
        snapshot.restore(tr, resume_path, stream)
        if cfg.progress:
            tr._say(f"{tr.run_dir}: resuming from {resume_path.name} (step {tr.step})")
    if tr.is_main:
        rundir.write_config(tr.run_dir, tr._config(), resumed=resume_path is not None)
    resume_step = tr.step if resume_path is not None else None
    tr.logger = RunLogger(tr.run_dir, resume_step, cfg.tensorboard, enabled=tr.is_main)
    candidates = auto_candidates(cfg.num_threads, tr.device, tr.world_size, tr.budget.active)
    tr.tuner = ThreadTuner(candidates) if candidates else None
    return stream, resume_path
