"""A model's training loss as a module: what Accelerate wraps (DDP / FSDP) and the engine calls.

``Objective(model)`` holds the trained module under ``model`` (its weights are what the engine
checkpoints, averages into the EMA and hands to evaluation) next to any frozen helpers the loss
needs (the world model's tokenizer, the tokenizer's LPIPS network); ``forward(batch, state)``
returns ``(scalar loss, {term: float or 0-dim tensor})``. Because the whole loss runs inside the
wrapped module's ``forward``, DistributedDataParallel sees every parameter the step uses, also
when the loss calls other methods of the model (``model.loss(...)``, several passes, branches
that leave some parameters unused on some steps) and overlaps the gradient all-reduce with the
backward pass.

``LossFunction(model, loss_fn)`` turns a plain ``loss_fn(model, batch, state)`` into one.
Frozen helpers registered as submodules stay in eval mode when the objective is put in training
mode (``frozen`` names them).
"""

from __future__ import annotations

from typing import Any

import torch
from torch import nn

from sampo.engine.state import LossFn, StepState


class Objective(nn.Module):
    """Base class: ``forward(batch, state) -> (loss, terms)``; the trained module is ``model``."""

    # names of submodules that are frozen helpers (kept in eval mode, never trained)
    frozen: tuple[str, ...] = ()

    def __init__(self, model: nn.Module) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: Any, state: StepState) -> tuple[torch.Tensor, dict[str, Any]]:
        raise NotImplementedError

    def train(self, mode: bool = True) -> Objective:
        super().train(mode)
        for name in self.frozen:
            module = getattr(self, name, None)
            if module is not None:
                module.eval()
        return self


class LossFunction(Objective):
    """An objective from a function ``loss_fn(model, batch, state) -> (loss, terms)``."""

    def __init__(self, model: nn.Module, loss_fn: LossFn) -> None:
        super().__init__(model)
        self.loss_fn = loss_fn

    def forward(self, batch: Any, state: StepState) -> tuple[torch.Tensor, dict[str, Any]]:
        return self.loss_fn(self.model, batch, state)
