"""Data-parallel training through Accelerate: the run's ``Accelerator`` and the two small
collectives on Python objects the engine needs beyond the wrapped backward pass.

``build_accelerator(cfg)`` sets up the process group from the launcher's environment
(``accelerate launch`` or ``torchrun``; one process without either) and picks how
``accelerator.prepare`` wraps the objective: DistributedDataParallel (``train.distributed=ddp``,
gradients averaged by all-reduce buckets that overlap the backward pass; rank 0's weights and
buffers broadcast at the start and the buffers at every forward) or FSDP2
(``train.distributed=fsdp``, parameters, gradients and optimiser state sharded across GPUs; see
``fsdp``). With a single process the objective is not wrapped at all.

Mixed precision stays the engine's own bf16 autocast (``sampo.core.precision``): Accelerate keeps
one mixed-precision setting per process, and one process may run several trainings in turn (the
quickstart, the tests) with different ones.
"""

from __future__ import annotations

import os
from typing import Any

import torch
from accelerate import Accelerator, FullyShardedDataParallelPlugin
from accelerate.utils import DistributedDataParallelKwargs, DistributedType
from accelerate.utils import broadcast_object_list as _broadcast_object_list
from accelerate.utils import gather_object as _gather_object

from sampo.core.config import ConfigError
from sampo.engine.config import TrainConfig


def accelerator_present() -> bool:
    """Whether a GPU-like device (CUDA, MPS, XPU) is visible."""
    mps = getattr(torch.backends, "mps", None)
    xpu = getattr(torch, "xpu", None)
    return bool(
        torch.cuda.is_available()
        or (mps is not None and mps.is_available())
        or (xpu is not None and xpu.is_available())
    )


def build_accelerator(cfg: TrainConfig) -> Accelerator:
    """The Accelerator of a run: CPU (multi-process over gloo) when forced or without a GPU."""
    cpu = cfg.cpu or not accelerator_present()
    handlers = [DistributedDataParallelKwargs(find_unused_parameters=cfg.find_unused_parameters)]
    plugin = None
    if cfg.distributed == "fsdp":
        if cpu:
            raise ConfigError(
                "train.distributed=fsdp: FSDP shards across GPUs and this run is on the CPU; "
                "use train.distributed=ddp"
            )
        # the objective is sharded as one unit (no auto-wrap), so the loss may call any method
        # of the model; full (not sharded) state dicts make the checkpoints those of DDP
        plugin = FullyShardedDataParallelPlugin(
            fsdp_version=2, auto_wrap_policy="no_wrap", state_dict_type="FULL_STATE_DICT"
        )
    # Accelerate sets up multi-process CPU training (gloo) only when told cpu=True.
    # mixed_precision="no": the engine's own autocast decides (also over `accelerate launch
    # --mixed_precision`, which would otherwise wrap the forward a second time)
    accelerator = Accelerator(
        cpu=cpu, mixed_precision="no", kwargs_handlers=handlers, fsdp_plugin=plugin
    )
    launched = int(os.environ.get("WORLD_SIZE", "1"))
    if launched > 1 and launched != accelerator.num_processes:
        raise RuntimeError(
            f"launched as {launched} processes (WORLD_SIZE) but Accelerate set up "
            f"{accelerator.num_processes}: the processes would train independently on "
            "duplicated data"
        )
    if cfg.distributed == "fsdp" and not uses_fsdp(accelerator):
        raise ConfigError(
            "train.distributed=fsdp: needs a multi-GPU launch (accelerate launch or torchrun "
            f"with several GPUs), got {accelerator.distributed_type.value} with "
            f"{accelerator.num_processes} process(es)"
        )
    return accelerator


def uses_fsdp(accelerator: Accelerator) -> bool:
    return accelerator.distributed_type == DistributedType.FSDP


def gather_objects(obj: Any) -> list[Any]:
    """Every rank's ``obj`` in rank order (picklable objects); ``[obj]`` in one process."""
    return list(_gather_object([obj]))


def broadcast_object(obj: Any) -> Any:
    """Rank 0's ``obj`` on every rank."""
    box = [obj]
    _broadcast_object_list(box, from_process=0)
    return box[0]
