"""What the engine does differently under FSDP2 (``train.distributed=fsdp``).

Accelerate's ``prepare`` shards the objective (one FSDP unit: parameters, gradients and the
optimiser state are split across the GPUs and gathered for the forward and backward passes). The
rest of the engine sees full tensors:

- before wrapping, rank 0's weights and buffers are copied to every rank (as DDP does on its
  own), so that ranks that initialised differently train one model;
- a checkpoint holds the full state: the model's weights and the optimiser state are gathered
  onto rank 0 (``torch.distributed.checkpoint.state_dict`` with ``full_state_dict``), written in
  the same files as a DDP run's, and a resume loads them back into the shards;
- evaluation, sampling and the saved model use a plain copy of the model that is refreshed from
  the gathered weights on the main process before each use; the EMA copy is plain too and is
  updated from each parameter gathered in turn.

The optimiser state of an FSDP checkpoint is keyed by parameter name (a DDP one by index), so a
run resumes under the ``train.distributed`` it was saved with.
"""

from __future__ import annotations

from typing import Any

import torch
from accelerate.utils import broadcast
from torch import nn

PREFIX = "model."  # the trained module inside the objective


@torch.no_grad()
def broadcast_module(module: nn.Module) -> None:
    """Copy rank 0's parameters and buffers into every rank's ``module`` (before wrapping)."""
    tensors = [p.data for p in module.parameters()] + [b for b in module.buffers()]
    if tensors:
        broadcast(tensors, from_process=0)


def _options(**kw: Any):
    from torch.distributed.checkpoint.state_dict import StateDictOptions

    return StateDictOptions(full_state_dict=True, **kw)


def gather_model_state(wrapped: nn.Module) -> dict[str, torch.Tensor]:
    """Collective: the full weights of the objective's ``model`` (on CPU; rank 0 only, the others
    get an empty dict)."""
    from torch.distributed.checkpoint.state_dict import get_model_state_dict

    state = get_model_state_dict(wrapped, options=_options(cpu_offload=True))
    return {k[len(PREFIX) :]: v for k, v in state.items() if k.startswith(PREFIX)}


def gather_optimizer_state(wrapped: nn.Module, optimizer: torch.optim.Optimizer) -> dict:
    """Collective: the full optimiser state, keyed by parameter name (rank 0; others: {})."""
    from torch.distributed.checkpoint.state_dict import get_optimizer_state_dict

    return get_optimizer_state_dict(wrapped, _raw(optimizer), options=_options(cpu_offload=True))


def load_optimizer_state(
    wrapped: nn.Module, optimizer: torch.optim.Optimizer, state: dict[str, Any]
) -> None:
    """Collective: load a full optimiser state (read by every rank) into this rank's shards."""
    from torch.distributed.checkpoint.state_dict import set_optimizer_state_dict

    set_optimizer_state_dict(wrapped, _raw(optimizer), state, options=_options())


def _raw(optimizer: torch.optim.Optimizer) -> torch.optim.Optimizer:
    while hasattr(optimizer, "optimizer"):  # Accelerate's AcceleratedOptimizer
        optimizer = optimizer.optimizer
    return optimizer


def full_tensor(t: torch.Tensor) -> torch.Tensor:
    """A sharded parameter (DTensor) gathered whole (collective); other tensors as they are."""
    return t.full_tensor() if hasattr(t, "full_tensor") else t
