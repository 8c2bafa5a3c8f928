"""Exponential moving average of the trainable weights, used for evaluation and sampling.

theta_ema <- d theta_ema + (1 - d) theta after every optimiser step, with the usual warm-up
d_n = min(decay, (1 + n) / (10 + n)) so that a young average follows the model instead of
staying at the initialisation. Buffers (e.g. norm statistics) are copied, not averaged.

``update()`` reads the model the average was made from; ``update(live)`` reads another module of
the same structure, e.g. the model after FSDP has replaced its parameters by shards, each
gathered whole in turn by ``full`` (a collective: every rank calls it).
"""

from __future__ import annotations

import copy
from collections.abc import Callable

import torch
from torch import nn


class EMA:
    """An averaged copy of ``model`` (same device, float32), frozen and in eval mode."""

    def __init__(self, model: nn.Module, decay: float) -> None:
        if not 0.0 < decay < 1.0:
            raise ValueError(f"ema_decay: must be in (0, 1), got {decay}")
        self.decay = decay
        self.num_updates = 0
        self.model = copy.deepcopy(model).eval().requires_grad_(False)
        names = {n for n, p in model.named_parameters() if p.requires_grad}
        self._names = names
        self._pairs = [
            (ep, p)
            for (n, ep), (_, p) in zip(self.model.named_parameters(), model.named_parameters())
            if n in names
        ]
        self._buffers = list(zip(self.model.buffers(), model.buffers()))

    def current_decay(self) -> float:
        n = self.num_updates
        return min(self.decay, (1.0 + n) / (10.0 + n))

    @torch.no_grad()
    def update(
        self,
        live: nn.Module | None = None,
        full: Callable[[torch.Tensor], torch.Tensor] = lambda t: t,
    ) -> None:
        d = self.current_decay()
        if live is None:
            pairs, buffers = self._pairs, self._buffers
        else:
            mine = dict(self.model.named_parameters())
            pairs = ((mine[n], p) for n, p in live.named_parameters() if n in self._names)
            buffers = zip(self.model.buffers(), live.buffers())
        for ema_p, p in pairs:
            ema_p.lerp_(full(p.detach()).to(ema_p.device, ema_p.dtype), 1.0 - d)
        for ema_b, b in buffers:
            ema_b.copy_(full(b))
        self.num_updates += 1
