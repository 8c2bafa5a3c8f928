"""The generic training engine: one loop for the world model and the tokenizer.

``Trainer(model, loss_fn, dataset, run_dir, config).fit()`` runs the same code on one CPU, one
GPU, or several processes under ``accelerate launch`` / ``torchrun`` (Accelerate sets up the
process group and devices; each rank reads its own shard of the data and gradients are averaged
across ranks, see ``distributed``). Per step it:

1. draws ``grad_accum`` micro-batches, runs ``loss_fn(model, batch, state)`` under bf16 autocast
   (or fp32) and back-propagates;
2. checks loss on every rank: a NaN/inf step is skipped (no update), ``max_nonfinite`` of them in
   a row stop the run with NonFiniteLossError; else averages and clips the gradients;
3. steps AdamW and the warm-up + cosine schedule, updates the EMA weights;
4. logs, checkpoints every ``ckpt_every`` steps, evaluates / samples on the main process.

``state`` carries the step and its schedule values (learning rate, and the self-forcing values of
Sec. III-E: p_roll, rollout batch, horizon K, omega_{k,s}), from which the world model's loss
builds eq. 22-23. SIGINT / SIGTERM (or ``max_minutes``) finish the current step, write a
checkpoint and return; ``resume="auto"`` continues from the newest valid one, and the continued
run reproduces the uninterrupted one exactly (fp32).

``time_budget_minutes`` fits the whole schedule into a wall-clock budget: the LR schedule's
position is ``max(step, steps * elapsed / budget)`` and the run completes when the elapsed time
reaches the budget (see ``config``). The elapsed time is the main process's, shared with the
other ranks by the step's all-reduce, so every rank uses the same learning rate and stops after
the same step.

The run directory is described in ``rundir``.
"""

from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, replace
from pathlib import Path
from typing import Any

import torch
from accelerate import Accelerator
from accelerate.utils import send_to_device
from torch import nn
from torch.utils.data import Dataset
from tqdm.auto import tqdm

from sampo.core.config import to_dict
from sampo.core.io import atomic_write_json
from sampo.core.precision import autocast, resolve_precision
from sampo.engine import checkpoint as ckpt
from sampo.engine import distributed as comm
from sampo.engine import rundir
from sampo.engine.config import TrainConfig
from sampo.engine.data import BatchStream
from sampo.engine.ema import EMA
from sampo.engine.logger import RunLogger
from sampo.engine.optim import build_adamw, build_scheduler
from sampo.engine.state import (
    EvalFn,
    LossFn,
    NonFiniteLossError,
    OptimizerFn,
    SampleFn,
    ScheduleFn,
    StepHook,
    StepState,
    TrainResult,
)

_LAST_VALUE_KEYS = ("lr", "epoch", "progress")  # logged as of a window's last step


def _accelerator_present() -> bool:
    mps = getattr(torch.backends, "mps", None)
    xpu = getattr(torch, "xpu", None)
    return bool(
        torch.cuda.is_available()
        or (mps is not None and mps.is_available())
        or (xpu is not None and xpu.is_available())
    )


def _scalar_loss(loss: Any) -> torch.Tensor:
    if not isinstance(loss, torch.Tensor) or loss.numel() != 1:
        raise TypeError(f"loss_fn must return (scalar loss tensor, dict); got loss {type(loss)}")
    if not loss.requires_grad:
        raise ValueError("loss_fn returned a loss that does not require grad (nothing to train)")
    return loss.reshape(()).float()


class Trainer:
    """Trains ``model`` by minimising ``loss_fn`` over ``dataset``; see the module docstring.

    ``loss_fn`` receives the model itself (not a wrapper), so it may call any of its methods.
    ``extra_config`` (e.g. ``{"model": ..., "data": ...}``) is saved next to ``train`` in
    ``config.yaml``.
    """

    def __init__(
        self,
        model: nn.Module,
        loss_fn: LossFn,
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
    ) -> None:
        config.validate()
        self.cfg = config
        self.run_dir = Path(run_dir)
        self.model = model
        self.loss_fn = loss_fn
        self.eval_fn, self.sample_fn, self.on_step = eval_fn, sample_fn, on_step
        self.schedule_fn = schedule_fn
        self._schedule_keys: set[str] = set()
        self.dataset, self.collate_fn = dataset, collate_fn
        self.optimizer_fn = optimizer_fn or build_adamw
        self.extra_config = extra_config or {}
        # Accelerate sets up multi-process CPU training (gloo) only when told cpu=True.
        self.accelerator = Accelerator(cpu=config.cpu or not _accelerator_present())
        self.device = self.accelerator.device
        self.rank, self.world_size = self.accelerator.process_index, self.accelerator.num_processes
        self.is_main = self.accelerator.is_main_process
        launched = int(os.environ.get("WORLD_SIZE", "1"))
        if launched > 1 and launched != self.world_size:
            raise RuntimeError(
                f"launched as {launched} processes (WORLD_SIZE) but Accelerate set up "
                f"{self.world_size}: the processes would train independently on duplicated data"
            )
        self.precision = resolve_precision(config.precision, self.device)
        self.global_batch = config.batch_size * config.grad_accum * self.world_size
        self.ema: EMA | None = None
        self.step = 0
        self.nonfinite_streak = 0
        self.nonfinite_total = 0
        self.train_time = 0.0
        # Wall clock of the time budget (seconds, monotonic); tests may replace it.
        self.clock: Callable[[], float] = time.monotonic
        # wall-clock seconds of the training loop in earlier invocations (in all, once it ends)
        self.wall_time = 0.0
        self._loop_start: float | None = None
        self._budget_elapsed = 0.0  # the main process's wall time at the last step's all-reduce
        self._stop_reason: str | None = None
        self._last_saved_step = -1

    def eval_model(self) -> nn.Module:
        """The weights evaluation uses: EMA if on, else the training weights."""
        return self.ema.model if self.ema is not None else self.model

    def request_stop(self, reason: str = "request") -> None:
        """Stop after the current step, as SIGINT does (checkpoint, status 'interrupted')."""
        self._stop_reason = self._stop_reason or reason

    # ------------------------------------------------------------------ time budget

    def _wall_time_now(self) -> float:
        """Wall-clock seconds of the training loop so far, earlier invocations included."""
        if self._loop_start is None:
            return self.wall_time
        return self.wall_time + (self.clock() - self._loop_start)

    def _schedule_position(self, update: int) -> float:
        """Position of the LR schedule for ``update``: the index, or ahead of it by the time
        budget, ``max(update, steps * elapsed / budget)``."""
        budget = 60.0 * self.cfg.time_budget_minutes
        if budget <= 0:
            return update
        return max(float(update), self.cfg.steps * self._budget_elapsed / budget)

    def _budget_spent(self) -> bool:
        budget = 60.0 * self.cfg.time_budget_minutes
        return budget > 0 and self._budget_elapsed >= budget

    # ------------------------------------------------------------------ resume

    def _restore(self, path: Path, stream: BatchStream) -> None:
        """Optimiser, scheduler, EMA, RNG and data position (the weights are loaded earlier)."""
        state = ckpt.read_state(path)
        opt = ckpt.load_torch(path, "optimizer.pt")
        try:
            self.optimizer.load_state_dict(opt["optimizer"])
            self.scheduler.load_state_dict(opt["scheduler"])
        except (ValueError, KeyError) as exc:
            raise ValueError(f"{path / 'optimizer.pt'}: does not fit this model: {exc}") from exc
        if self.ema is not None:
            if (path / "ema.safetensors").exists():
                ckpt.load_weights(self.ema.model, path, ema=True)
                self.ema.num_updates = int(opt.get("ema_updates", 0))
            else:
                warnings.warn(f"{path}: no EMA weights; EMA restarts from the model", stacklevel=3)
        rngs = ckpt.load_torch(path, "rng.pt")
        if len(rngs) == self.world_size:
            ckpt.restore_rng(rngs[self.rank])
        else:
            warnings.warn(
                f"{path}: saved by {len(rngs)} process(es), resumed on {self.world_size}: the "
                "RNG streams are reseeded (the run continues, but not bit-exactly)",
                RuntimeWarning,
                stacklevel=3,
            )
            ckpt.seed_everything(self.cfg.seed + 1_000_003 * int(state["step"]) + self.rank)
        self.step = int(state["step"])
        self.nonfinite_streak = int(state.get("nonfinite_streak", 0))
        self.nonfinite_total = int(state.get("nonfinite_total", 0))
        self.train_time = float(state.get("train_time_s", 0.0))
        self.wall_time = float(state.get("wall_time_s", self.train_time))
        stream.seek(int(state["epoch"]), int(state["samples_in_epoch"]))
        self._last_saved_step = self.step

    # ------------------------------------------------------------------ checkpoints

    def save_checkpoint(self, target: Path, stream: BatchStream) -> None:
        """Collective: every rank calls it; the main process writes ``target``."""
        rngs = comm.gather_objects(ckpt.capture_rng())
        if self.is_main:
            state = {
                "step": self.step,
                "epoch": stream.epoch,
                "samples_in_epoch": stream.samples_in_epoch,
                "world_size": self.world_size,
                "global_batch": self.global_batch,
                "nonfinite_streak": self.nonfinite_streak,
                "nonfinite_total": self.nonfinite_total,
                "train_time_s": self.train_time,
                "wall_time_s": self._wall_time_now(),
                "precision": self.precision,
            }
            opt = {
                "optimizer": self.optimizer.state_dict(),
                "scheduler": self.scheduler.state_dict(),
                "ema_updates": self.ema.num_updates if self.ema is not None else 0,
            }
            ema_model = self.ema.model if self.ema is not None else None
            ckpt.write_checkpoint(target, self.model, opt, rngs, state, ema_model)
            if target.parent == self.run_dir / "checkpoints":
                ckpt.prune_checkpoints(target.parent, self.cfg.keep_last)
        self._last_saved_step = self.step
        self.accelerator.wait_for_everyone()

    def _step_checkpoint(self, stream: BatchStream) -> None:
        self.save_checkpoint(self.run_dir / "checkpoints" / ckpt.step_dir_name(self.step), stream)

    # ------------------------------------------------------------------ callbacks

    def _run_callback(self, fn: Callable[[], Any], step: int) -> Any:
        """Main process only, eval mode, no grad, isolated RNG; the others wait."""
        out = None
        if self.is_main:
            model = self.eval_model()
            was_training = model.training
            model.eval()
            try:
                rng = ckpt.isolated_rng(self.cfg.seed + step)
                with rng, torch.no_grad(), autocast(self.precision, self.device):
                    out = fn()
            finally:
                model.train(was_training)
        self.accelerator.wait_for_everyone()
        return out

    def evaluate(self, step: int) -> dict[str, float]:
        if self.eval_fn is None:
            return {}
        eval_fn = self.eval_fn
        metrics = self._run_callback(lambda: eval_fn(self.eval_model(), step), step) or {}
        metrics = {k: float(v) for k, v in metrics.items()}
        if metrics:  # an eval_fn may return {} to skip a step
            self.logger.log(step, metrics, kind="eval")
        return metrics

    def sample(self, step: int) -> None:
        if self.sample_fn is None:
            return
        out_dir = self.run_dir / "samples" / ckpt.step_dir_name(step)
        if self.is_main:
            out_dir.mkdir(parents=True, exist_ok=True)
        sample_fn = self.sample_fn
        self._run_callback(lambda: sample_fn(self.eval_model(), step, out_dir), step)

    # ------------------------------------------------------------------ signals

    def _on_signal(self, signum: int, frame: Any) -> None:
        name = signal.Signals(signum).name
        if self._stop_reason is not None:
            raise KeyboardInterrupt(f"second {name}: aborting without a checkpoint")
        self._stop_reason = name
        if self.is_main:
            print(
                f"\n[sampo] {name}: finishing step {self.step + 1}, then writing a checkpoint "
                "(send it again to abort at once)",
                file=sys.stderr,
                flush=True,
            )

    def _install_signals(self) -> dict[int, Any]:
        if threading.current_thread() is not threading.main_thread():
            return {}
        return {s: signal.signal(s, self._on_signal) for s in (signal.SIGINT, signal.SIGTERM)}

    # ------------------------------------------------------------------ one step

    def _forward_backward(self, stream: BatchStream, base: StepState) -> tuple[list, dict]:
        """The micro-batches of one step: losses (detached) and summed loss terms."""
        losses: list[torch.Tensor] = []
        terms: dict[str, torch.Tensor] = {}
        for micro in range(self.cfg.grad_accum):
            batch = send_to_device(stream.next(), self.device, non_blocking=True)
            state = replace(base, micro_step=micro, epoch=stream.epoch)
            with autocast(self.precision, self.device):
                loss, parts = self.loss_fn(self.model, batch, state)
            loss = _scalar_loss(loss)
            (loss / self.cfg.grad_accum).backward()
            losses.append(loss.detach())
            for k, v in (parts or {}).items():
                v = v.detach() if isinstance(v, torch.Tensor) else v
                v = torch.as_tensor(v, dtype=torch.float32, device=self.device).reshape(())
                terms[k] = terms[k] + v if k in terms else v
        return losses, terms

    def _train_step(self, stream: BatchStream) -> tuple[dict[str, float] | None, bool]:
        """One optimiser step. Returns (its record, or None if skipped as non-finite; stop?)."""
        cfg = self.cfg
        schedule = self.schedule_fn(self.step) if self.schedule_fn else None
        schedule_log = schedule.as_log() if hasattr(schedule, "as_log") else {}
        self._schedule_keys.update(schedule_log)
        lr = float(self.scheduler.get_last_lr()[0])
        base = StepState(
            step=self.step,
            total_steps=cfg.steps,
            epoch=stream.epoch,
            micro_step=0,
            lr=lr,
            precision=self.precision,
            device=self.device,
            rank=self.rank,
            world_size=self.world_size,
            schedule=schedule,
        )
        t0 = time.perf_counter()
        self.model.train()
        losses, terms = self._forward_backward(stream, base)

        # one all-reduce for: mean loss, non-finite flag, stop flag, the main process's wall time
        # (for the time budget), terms, which params have grads
        params = [p for g in self.optimizer.param_groups for p in g["params"]]
        loss_mean = torch.stack(losses).mean()
        bad = (~torch.isfinite(loss_mean)).float()
        stop = torch.tensor(float(self._stop_reason is not None), device=self.device)
        elapsed = torch.tensor(self._wall_time_now() if self.is_main else 0.0, device=self.device)
        keys = sorted(terms)
        has_grad = torch.tensor([p.grad is not None for p in params], device=self.device).float()
        head = [loss_mean, bad, stop, elapsed, *[terms[k] / cfg.grad_accum for k in keys]]
        vals = comm.all_reduce_sum(torch.cat([torch.stack(head), has_grad])).tolist()
        self._budget_elapsed = vals[3]
        n, k0 = self.world_size, 4 + len(keys)
        record = {"loss": vals[0] / n, **{k: v / n for k, v in zip(keys, vals[4:k0])}}
        record.update(lr=lr, epoch=float(stream.epoch), **schedule_log)
        stop_now = vals[2] > 0
        grad_norm = float("nan")
        if vals[1] == 0:  # all losses finite: average, then clip (the norm is the same everywhere)
            comm.average_gradients(params, [v > 0 for v in vals[k0:]])
            max_norm = cfg.grad_clip if cfg.grad_clip > 0 else float("inf")
            grad_norm = float(torch.nn.utils.clip_grad_norm_(params, max_norm))
        record["grad_norm"] = grad_norm
        if not (math.isfinite(record["loss"]) and math.isfinite(grad_norm)):
            self.optimizer.zero_grad(set_to_none=True)
            self.nonfinite_streak += 1
            self.nonfinite_total += 1
            self._on_nonfinite(record)
            return None, stop_now
        self.optimizer.step()
        self.scheduler.step()  # the next update's LR, at _schedule_position(step + 1)
        self.optimizer.zero_grad(set_to_none=True)
        comm.broadcast_module(self.model, buffers_only=True)
        if self.ema is not None:
            self.ema.update()
        self.step += 1
        self.nonfinite_streak = 0
        if cfg.time_budget_minutes > 0:
            record["progress"] = min(1.0, self._schedule_position(self.step) / cfg.steps)
        record["step_time"] = time.perf_counter() - t0
        self.train_time += record["step_time"]
        return record, stop_now

    def _on_nonfinite(self, record: dict[str, float]) -> None:
        self.logger.log(self.step + 1, record, kind="nonfinite")
        if self.is_main:
            warnings.warn(
                f"step {self.step + 1}: non-finite loss {record['loss']} / grad norm "
                f"{record['grad_norm']}: update skipped ({self.nonfinite_streak} in a row, "
                f"the run stops at {self.cfg.max_nonfinite})",
                RuntimeWarning,
                stacklevel=3,
            )
        if self.nonfinite_streak >= self.cfg.max_nonfinite:
            raise NonFiniteLossError(
                f"{self.run_dir}: {self.nonfinite_streak} consecutive non-finite steps "
                f"(loss {record['loss']}, grad norm {record['grad_norm']}) after step {self.step}; "
                f"training stopped. The last good checkpoint is the newest under "
                f"{self.run_dir / 'checkpoints'}; lower lr or grad_clip, or check the data."
            )

    # ------------------------------------------------------------------ the run

    def _setup(self) -> tuple[BatchStream, Path | None]:
        cfg = self.cfg
        resume_path = rundir.find_resume(self.run_dir, cfg.resume) if self.is_main else None
        found = comm.broadcast_object(str(resume_path) if resume_path else None)
        resume_path = Path(found) if found else None
        self.model.to(self.device)
        if resume_path is not None:
            ckpt.load_weights(self.model, resume_path)
        else:
            ckpt.seed_everything(cfg.seed + self.rank)
        comm.broadcast_module(self.model)  # every rank starts from rank 0's weights
        self.ema = EMA(self.model, cfg.ema_decay) if cfg.ema else None
        self.optimizer = self.optimizer_fn(self.model, cfg)
        self.scheduler = build_scheduler(self.optimizer, cfg, self._schedule_position)
        stream = BatchStream(
            self.dataset,
            cfg.batch_size,
            cfg.seed,
            self.rank,
            self.world_size,
            cfg.num_workers,
            self.collate_fn,
            pin_memory=self.device.type == "cuda",
        )
        if resume_path is not None:
            self._restore(resume_path, stream)
        if self.is_main:
            config = {"train": to_dict(cfg), **self.extra_config}
            rundir.write_config(self.run_dir, config, resumed=resume_path is not None)
        resume_step = self.step if resume_path is not None else None
        self.logger = RunLogger(self.run_dir, resume_step, cfg.tensorboard, enabled=self.is_main)
        return stream, resume_path

    def fit(self) -> TrainResult:
        """Train to ``config.steps`` (or until stopped); returns the run summary."""
        cfg = self.cfg
        if self.is_main:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        done = None
        if cfg.resume != "none":
            done = rundir.completed_summary(self.run_dir, cfg.steps, cfg.time_budget_minutes)
        if done is not None:  # nothing left to do
            return TrainResult(
                **{k: v for k, v in done.items() if k in TrainResult.__dataclass_fields__}
            )
        stream, resume_path = self._setup()
        old_handlers = self._install_signals()
        started = self._loop_start = self.clock()
        self._budget_elapsed = self.wall_time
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
            while self.step < cfg.steps and not self._budget_spent():
                if cfg.max_minutes and self.clock() - started > 60.0 * cfg.max_minutes:
                    self.request_stop("time budget")  # synchronised by the step's all-reduce
                record, stop = self._train_step(stream)
                if record is not None:
                    bar.update(1)
                    window.append(record)
                    if self.step % cfg.log_every == 0 or self.step == cfg.steps:
                        last = self._log_window(window)
                        window = []
                        bar.set_postfix(loss=f"{last['loss']:.4g}", lr=f"{last['lr']:.2e}")
                    if self.on_step is not None:
                        self.on_step(self, self.step, record)
                    if cfg.ckpt_every and self.step % cfg.ckpt_every == 0:
                        self._step_checkpoint(stream)
                    if cfg.eval_every and self.step % cfg.eval_every == 0:
                        eval_metrics = self.evaluate(self.step)
                    if cfg.sample_every and self.step % cfg.sample_every == 0:
                        self.sample(self.step)
                    # a hook's request: at once alone; with several ranks at the next step's
                    # all-reduce, so that every rank stops after the same step
                    stop = stop or (self.world_size == 1 and self._stop_reason is not None)
                if stop:
                    break
            if window:
                last = self._log_window(window)
            self.wall_time, self._loop_start = self._wall_time_now(), None
            done_by_budget = self._budget_spent()
            status = "completed" if self.step >= cfg.steps or done_by_budget else "interrupted"
            if status == "interrupted":
                if self._last_saved_step != self.step:
                    self._step_checkpoint(stream)
            else:
                if not (cfg.eval_every and self.step % cfg.eval_every == 0):
                    eval_metrics = self.evaluate(self.step) or eval_metrics
                if not (cfg.sample_every and self.step % cfg.sample_every == 0):
                    self.sample(self.step)
                self.save_checkpoint(self.run_dir / "final", stream)
            result = self._result(status, last, eval_metrics, resume_path)
            if self.is_main:
                atomic_write_json(self.run_dir / "metrics.json", asdict(result))
            return result
        except NonFiniteLossError as exc:
            if self.is_main:
                failed = asdict(self._result("nonfinite", last, eval_metrics, resume_path))
                atomic_write_json(self.run_dir / "metrics.json", {**failed, "error": str(exc)})
            raise
        finally:
            bar.close()
            self.logger.close()
            for s, h in old_handlers.items():
                signal.signal(s, h)

    def _log_window(self, window: list[dict[str, float]]) -> dict[str, float]:
        """Means over the window's steps (a term only over the steps that report it), clips/s
        over their time, and the schedule values of the last step."""
        sums: dict[str, list[float]] = {}
        for r in window:
            for k, v in r.items():
                if k not in _LAST_VALUE_KEYS and k != "step_time":
                    sums.setdefault(k, []).append(v)
        out = {k: sum(v) / len(v) for k, v in sums.items()}
        out.update({k: window[-1][k] for k in _LAST_VALUE_KEYS if k in window[-1]})
        step_time = sum(r["step_time"] for r in window)
        out["clips_per_s"] = self.global_batch * len(window) / max(1e-9, step_time)
        self.logger.log(self.step, out, kind="train")
        return out

    def _result(
        self, status: str, last: dict[str, float], metrics: dict[str, float], resumed: Path | None
    ) -> TrainResult:
        skip = {*_LAST_VALUE_KEYS, *self._schedule_keys, "clips_per_s", "grad_norm", "loss"}
        return TrainResult(
            status=status,
            step=self.step,
            run_dir=str(self.run_dir),
            precision=self.precision,
            world_size=self.world_size,
            global_batch=self.global_batch,
            stop_reason=self._stop_reason if status == "interrupted" else None,
            final_loss=last.get("loss"),
            final_terms={k: v for k, v in last.items() if k not in skip},
            eval=metrics,
            clips_per_s=self.step * self.global_batch / self.train_time
            if self.train_time
            else None,
            train_time_s=self.train_time,
            wall_time_s=self._wall_time_now(),
            time_budget_bound=status == "completed" and self.step < self.cfg.steps,
            nonfinite_skipped=self.nonfinite_total,
            resumed_from=str(resumed) if resumed else None,
        )
