"""The generic training engine: one loop for the world model and the tokenizer.

``Trainer(objective, dataset, run_dir, config).fit()`` minimises an ``Objective`` (a model's loss
as a module, ``objective``) with the same code on one CPU, one GPU, or several processes and
machines under ``accelerate launch`` / ``torchrun``: Accelerate wraps the objective (DDP, or FSDP2;
``parallel``) and each rank reads its own shard of the data (``data``). Per step (``step``):
``grad_accum`` micro-batches, the NaN guard, clipping, AdamW and the warm-up + cosine schedule,
the EMA. The loop logs on the main process, checkpoints every ``ckpt_every`` steps
(``snapshot``), evaluates and samples (``callbacks``); SIGINT / SIGTERM or ``max_minutes`` stop it
after a step with a checkpoint (``signals``) and ``resume="auto"`` continues exactly (fp32).
``time_budget_minutes`` fits the schedule into a wall-clock budget (``budget``), with the CPU
thread count measured (``threads``). The set-up before the first step is ``prepare``, the
thread count and budget projection after each step ``pace``; the run directory is described in
``rundir``.
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from torch import nn
from torch.utils.data import Dataset
from tqdm.auto import tqdm

from sampo.core.config import to_dict
from sampo.core.io import atomic_write_json
from sampo.core.precision import resolve_precision
from sampo.engine import callbacks, fsdp, pace, rundir, snapshot, summary
from sampo.engine import checkpoint as ckpt
from sampo.engine.budget import ShortfallCheck, TimeBudget
from sampo.engine.config import TrainConfig
from sampo.engine.data import BatchStream
from sampo.engine.ema import EMA
from sampo.engine.objective import Objective
from sampo.engine.optim import build_adamw
from sampo.engine.parallel import build_accelerator, uses_fsdp
from sampo.engine.prepare import prepare
from sampo.engine.signals import StopSignals
from sampo.engine.state import (
    EvalFn,
    NonFiniteLossError,
    OptimizerFn,
    SampleFn,
    ScheduleFn,
    StepHook,
    TrainResult,
)
from sampo.engine.step import train_step
from sampo.engine.threads import ThreadTuner


class Trainer:
    """Trains ``objective.model`` by minimising ``objective`` over ``dataset``; see the module
    docstring. ``extra_config`` (e.g. ``{"model": ..., "data": ...}``) is saved next to
    ``train`` in ``config.yaml``. ``same_config``: a resume under other settings is refused
    (``rundir.check_same_config``; what the commands use) instead of warned about."""

    def __init__(
        self,
        objective: Objective,
        dataset: Dataset,
        run_dir: str | Path,
        config: TrainConfig,
        *,
        eval_fn: EvalFn | None = None,
        sample_fn: SampleFn | None = None,
        collate_fn: Callable[[list[Any]], Any] | None = None,
        optimizer_fn: OptimizerFn | None = None,
        on_step: StepHook | None = None,
        schedule_fn: ScheduleFn | None = None,
        extra_config: dict[str, Any] | None = None,
        same_config: bool = False,
    ) -> None:
        if not isinstance(objective, Objective):
            raise TypeError(
                "Trainer: the first argument is an Objective (a subclass, or "
                f"sampo.engine.LossFunction(model, loss_fn)), got {type(objective).__name__}"
            )
        config.validate()
        self.cfg = config
        self.run_dir = Path(run_dir)
        self.objective = objective
        self.model: nn.Module = objective.model
        self.wrapped: nn.Module = objective  # what Accelerate returns from prepare (in fit)
        self.eval_fn, self.sample_fn, self.on_step = eval_fn, sample_fn, on_step
        self.schedule_fn = schedule_fn
        self.schedule_keys: set[str] = set()
        self.dataset, self.collate_fn = dataset, collate_fn
        self.optimizer_fn = optimizer_fn or build_adamw
        self.extra_config, self.same_config = extra_config or {}, same_config
        self.accelerator = build_accelerator(config)
        self.device = self.accelerator.device
        self.rank, self.world_size = self.accelerator.process_index, self.accelerator.num_processes
        self.is_main = self.accelerator.is_main_process
        self.sharded = uses_fsdp(self.accelerator)
        self.precision = resolve_precision(config.precision, self.device)
        self.global_batch = config.batch_size * config.grad_accum * self.world_size
        self.budget = TimeBudget(config.steps, config.time_budget_minutes)
        self.ema: EMA | None = None
        self.tuner: ThreadTuner | None = None
        self._plain: nn.Module | None = None  # FSDP: a whole copy of the model, main process
        self.step = 0
        self.nonfinite_streak = 0
        self.nonfinite_total = 0
        self.train_time = 0.0
        self.stop_reason: str | None = None
        self.last_saved_step = -1
        self.shortfall = ShortfallCheck(self.budget)

    @property
    def clock(self) -> Callable[[], float]:
        """The wall clock of the time budget and step times (tests may replace it)."""
        return self.budget.clock

    @clock.setter
    def clock(self, fn: Callable[[], float]) -> None:
        self.budget.clock = fn

    def eval_model(self) -> nn.Module:
        """The weights evaluation uses: EMA if on, else the training weights."""
        if self.ema is not None:
            return self.ema.model
        return self._plain if self.sharded else self.model

    def weights_module(self) -> nn.Module:
        """The module whose weights a checkpoint writes (main process)."""
        return self._plain if self.sharded else self.model

    def refresh_plain_copy(self) -> None:
        """FSDP, collective: gather the weights into the main process's plain copy."""
        state = fsdp.gather_model_state(self.wrapped)
        if self.is_main:
            self._plain.load_state_dict(state)

    def request_stop(self, reason: str = "request") -> None:
        """Stop after the current step, as SIGINT does (checkpoint, status 'interrupted')."""
        self.stop_reason = self.stop_reason or reason

    def save_checkpoint(self, target: Path, stream: BatchStream) -> None:
        snapshot.save(self, target, stream)

    def evaluate(self, step: int) -> dict[str, float]:
        return callbacks.evaluate(self, step)

    def sample(self, step: int) -> None:
        callbacks.sample(self, step)

    # ------------------------------------------------------------------ set-up and pace

    def _config(self) -> dict[str, Any]:
        """What ``config.yaml`` records: the engine's settings and the caller's."""
        return {"train": to_dict(self.cfg), **self.extra_config}

    def _say(self, message: str) -> None:
        if self.is_main:
            tqdm.write(message, file=sys.stderr)

    # ------------------------------------------------------------------ the run

    def fit(self) -> TrainResult:
        """Train to ``config.steps`` (or until stopped); returns the run summary."""
        cfg = self.cfg
        if self.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        done = None
        if self.same_config and cfg.resume == "auto" and rundir.has_checkpoint(self.run_dir):
            rundir.check_same_config(self.run_dir, self._config())
        if cfg.resume != "none":
            done = rundir.completed_summary(self.run_dir, cfg.steps, cfg.time_budget_minutes)
        if done is not None:  # nothing left to do
            return TrainResult(
                **{k: v for k, v in done.items() if k in TrainResult.__dataclass_fields__}
            )
        threads = torch.get_num_threads()
        if cfg.num_threads > 0:
            torch.set_num_threads(cfg.num_threads)
        try:
            return self._fit()
        finally:
            torch.set_num_threads(threads)

    def _fit(self) -> TrainResult:
        cfg = self.cfg
        stream, resume_path = prepare(self)
        signals = StopSignals(self)
        started = self.budget.start()
        bar = tqdm(
            total=cfg.steps,
            initial=self.step,
            desc="train",
            disable=not (self.is_main and cfg.progress),
            dynamic_ncols=True,
        )
        window: list[dict[str, float]] = []
        last: dict[str, float] = {}
        eval_metrics: dict[str, float] = {}
        try:
            while self.step < cfg.steps and not self.budget.spent():
                if cfg.max_minutes and self.clock() - started > 60.0 * cfg.max_minutes:
                    self.request_stop("time budget")  # synchronised by the step's reduction
                record, stop = train_step(self, stream)
                if record is not None:
                    bar.update(1)
                    window.append(record)
                    if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                        last = summary.log_window(self, window)
                        window = []
                        post = {"loss": f"{last['loss']:.4g}", "lr": f"{last['lr']:.2e}"}
                        if self.budget.active:  # the bar's ETA counts cfg.steps, not the budget
                            post["budget_left"] = f"{self.budget.left() / 60:.1f}min"
                        bar.set_postfix(post)
                    pace.after_step(self, record)
                    if self.on_step is not None:
                        self.on_step(self, self.step, record)
                    if cfg.ckpt_every and self.step % cfg.ckpt_every == 0:
                        self._step_checkpoint(stream)
                    if cfg.eval_every and self.step % cfg.eval_every == 0:
                        eval_metrics = self.evaluate(self.step)
                    if cfg.sample_every and self.step % cfg.sample_every == 0:
                        self.sample(self.step)
                    # a hook's request: at once alone; with several ranks at the next step's
                    # reduction, so that every rank stops after the same step
                    stop = stop or (self.world_size == 1 and self.stop_reason is not None)
                if stop:
                    break
            if window:
                last = summary.log_window(self, window)
            self.budget.stop()
            done_by_budget = self.budget.spent()
            status = "completed" if self.step >= cfg.steps or done_by_budget else "interrupted"
            if status == "interrupted":
                if self.last_saved_step != self.step:
                    self._step_checkpoint(stream)
            else:
                if not (cfg.eval_every and self.step % cfg.eval_every == 0):
                    eval_metrics = self.evaluate(self.step) or eval_metrics
                if not (cfg.sample_every and self.step % cfg.sample_every == 0):
                    self.sample(self.step)
                self.save_checkpoint(self.run_dir / "final", stream)
            result = summary.result(self, status, last, eval_metrics, resume_path)
            if self.is_main:
                atomic_write_json(self.run_dir / "metrics.json", asdict(result))
            return result
        except NonFiniteLossError as exc:
            if self.is_main:
                failed = asdict(summary.result(self, "nonfinite", last, eval_metrics, resume_path))
                atomic_write_json(self.run_dir / "metrics.json", {**failed, "error": str(exc)})
            raise
        finally:
            bar.close()
            self.logger.close()
            signals.restore()

    def _step_checkpoint(self, stream: BatchStream) -> None:
        self.save_checkpoint(self.run_dir / "checkpoints" / ckpt.step_dir_name(self.step), stream)
