"""The collective operations of data-parallel training (no-ops in a single process).

Gradients are averaged explicitly after the backward pass instead of through a DDP wrapper, so a
loss function may call any method of the model (``model.loss(...)``, ``model.planner(...)``,
several forward passes, branches that leave parameters unused on some steps): only the gradients
matter. A parameter without a gradient on some ranks counts as zero there; one without a gradient
on every rank keeps ``grad=None``, as in a single process. Rank 0's weights and buffers are the
reference: they are broadcast at the start and the buffers after every step, as DDP does.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import torch
import torch.distributed as dist
from torch import nn

BUCKET_BYTES = 64 << 20


def is_distributed() -> bool:
    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def _buckets(
    tensors: list[torch.Tensor], limit: int = BUCKET_BYTES
) -> Iterator[list[torch.Tensor]]:
    """Consecutive groups of tensors of one dtype and device, each under ``limit`` bytes."""
    bucket: list[torch.Tensor] = []
    size = 0
    for t in tensors:
        nbytes = t.numel() * t.element_size()
        if bucket and (
            size + nbytes > limit or t.dtype != bucket[0].dtype or t.device != bucket[0].device
        ):
            yield bucket
            bucket, size = [], 0
        bucket.append(t)
        size += nbytes
    if bucket:
        yield bucket


def _flat_apply(tensors: list[torch.Tensor], op: str) -> None:
    for bucket in _buckets(tensors):
        flat = torch.cat([t.reshape(-1) for t in bucket])
        if op == "mean":
            dist.all_reduce(flat, op=dist.ReduceOp.SUM)
            flat /= dist.get_world_size()
        else:
            dist.broadcast(flat, src=0)
        offset = 0
        for t in bucket:
            t.copy_(flat[offset : offset + t.numel()].view_as(t))
            offset += t.numel()


def all_reduce_sum(t: torch.Tensor) -> torch.Tensor:
    if is_distributed():
        dist.all_reduce(t, op=dist.ReduceOp.SUM)
    return t


def average_gradients(params: list[torch.Tensor], has_grad_anywhere: list[bool]) -> None:
    """Average ``p.grad`` over ranks for every parameter that has a gradient on some rank."""
    if not is_distributed():
        return
    grads = []
    for p, used in zip(params, has_grad_anywhere):
        if used:
            if p.grad is None:
                p.grad = torch.zeros_like(p)
            grads.append(p.grad)
    _flat_apply(grads, "mean")


@torch.no_grad()
def broadcast_module(module: nn.Module, buffers_only: bool = False) -> None:
    """Copy rank 0's parameters (unless ``buffers_only``) and buffers to every rank."""
    if not is_distributed():
        return
    tensors = [] if buffers_only else [p.data for p in module.parameters()]
    tensors += [b for b in module.buffers() if b.dtype != torch.bool]
    _flat_apply([t for t in tensors if t.numel() > 0], "broadcast")


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's ``obj``, in rank order (picklable objects)."""
    if not is_distributed():
        return [obj]
    out: list[Any] = [None] * dist.get_world_size()
    dist.all_gather_object(out, obj)
    return out


def broadcast_object(obj: Any) -> Any:
    """Rank 0's ``obj`` on every rank."""
    if not is_distributed():
        return obj
    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]
