"""A toy problem for the training-engine tests: noisy linear regression, small and exact in fp32."""

from __future__ import annotations

import random
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.utils.data import Dataset

from sampo.engine import LossFunction, StepState, TrainConfig, Trainer
from sampo.engine.logger import read_log

DIM = 4
TRUE_W = torch.tensor([1.0, -2.0, 0.5, 3.0])


class RegressionData(Dataset):
    """y = x . w + 0.1; every item also carries its index, to check the data order."""

    def __init__(self, n: int = 40, seed: int = 0) -> None:
        g = torch.Generator().manual_seed(seed)
        self.x = torch.randn(n, DIM, generator=g)
        self.y = self.x @ TRUE_W + 0.1

    def __len__(self) -> int:
        return len(self.x)

    def __getitem__(self, i: int) -> dict[str, Any]:
        return {"x": self.x[i], "y": self.y[i], "index": i}


def make_model(seed: int = 0) -> nn.Module:
    torch.manual_seed(seed)
    return nn.Linear(DIM, 1)


def mse_loss(model: nn.Module, batch: dict, state: StepState) -> tuple[torch.Tensor, dict]:
    pred = model(batch["x"]).squeeze(-1)
    loss = (pred.float() - batch["y"]).square().mean()
    return loss, {"mse": loss.detach()}


def noisy_loss(model: nn.Module, batch: dict, state: StepState) -> tuple[torch.Tensor, dict]:
    """Uses the torch, numpy and python RNGs and the schedule, so a resume must restore them."""
    pred = model(batch["x"]).squeeze(-1) + 0.05 * torch.randn(len(batch["y"]))
    mse = (pred - batch["y"]).square().mean()
    jitter = 1.0 + 0.01 * float(np.random.rand()) + 0.01 * random.random()
    p_roll = state.schedule.p_roll if state.schedule is not None else 0.0
    loss = mse * jitter * (1.0 + p_roll)
    return loss, {"mse": mse.detach(), "p_roll_seen": p_roll}


def fast_config(**overrides: Any) -> TrainConfig:
    base: dict[str, Any] = dict(
        steps=12,
        batch_size=8,
        lr=0.05,
        warmup_steps=2,
        precision="fp32",
        ckpt_every=0,
        log_every=1,
        progress=False,
        tensorboard=False,
        resume="auto",
    )
    base.update(overrides)
    cfg = TrainConfig(**base)
    cfg.validate()
    return cfg


@dataclass(frozen=True)
class ToySchedule:
    """A model's per-step schedule as the engine sees it: any value, logged via ``as_log``."""

    p_roll: float
    flag: bool

    def as_log(self) -> dict[str, float]:
        return {"p_roll": self.p_roll, "flag_frac": float(self.flag)}


def toy_schedule(step: int) -> ToySchedule:
    return ToySchedule(p_roll=min(1.0, step / 10) * 0.5, flag=step % 3 == 0)


def resumable_config(**overrides: Any) -> TrainConfig:
    """Grad accumulation, EMA, and epochs crossed mid-step (40 samples, 16 per step): everything a
    resume has to restore."""
    return fast_config(grad_accum=2, ema_decay=0.9, **overrides)


def reference_and_stopped_run(tmp_path: Path, data: Dataset) -> tuple[Path, TrainConfig]:
    """A whole ``resumable_config`` run of the noisy loss in ``tmp_path/ref``, and the same run in
    ``tmp_path/run`` with a checkpoint every 4 steps, stopped after step 8: returns the stopped
    run's folder and its config (to resume it with)."""
    Trainer(
        LossFunction(make_model(), noisy_loss), data, tmp_path / "ref", resumable_config()
    ).fit()

    def stop_at_8(trainer, step, record):
        if step == 8:
            trainer.request_stop()

    run = tmp_path / "run"
    cfg = resumable_config(ckpt_every=4)
    Trainer(LossFunction(make_model(), noisy_loss), data, run, cfg, on_step=stop_at_8).fit()
    return run, cfg


def train_losses(run_dir: Path) -> dict[int, float]:
    return {r["step"]: r["loss"] for r in read_log(run_dir, kind="train")}


def weights(model: nn.Module) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}
