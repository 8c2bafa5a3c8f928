"""One rank of the 2-process FSDP test: ``torchrun --nproc_per_node 2 -m tests.engine.fsdp_worker``.

Accelerate enables FSDP only on GPUs, so this worker builds a CPU (gloo) Accelerator and marks
its state as FSDP before the trainer uses it: ``accelerator.prepare`` then runs Accelerate's real
FSDP2 path (``fully_shard`` of the objective, the optimiser switched to the sharded parameters)
on the CPU. Writes ``OUT/rank<r>.json`` with, for the runs in RUN_ROOT:

* ``accum``: 2 micro-batches of 2 per rank (the first without gradient sync) with EMA;
* ``ref`` / ``resumed``: a noisy run, uninterrupted, and stopped after step 2 then resumed;
* ``plain``: no EMA, evaluated every step (evaluation sees the gathered weights);
* ``groups``: the bias at a tenth of the rate (``build_adamw``'s ``lr_scales``), 2 steps, then a
  resume at another scale, which must be refused (``refused``: the error, or None).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch
from accelerate import Accelerator, FullyShardedDataParallelPlugin
from accelerate.state import AcceleratorState, PartialState
from accelerate.utils import DistributedType

import sampo.engine.trainer as trainer_module
from sampo.engine import LossFunction, Trainer
from sampo.engine.optim import build_adamw
from tests.engine.train_toy import RegressionData, fast_config, make_model, mse_loss, noisy_loss


def fsdp_on_cpu(cfg):
    plugin = FullyShardedDataParallelPlugin(
        fsdp_version=2, auto_wrap_policy="no_wrap", state_dict_type="FULL_STATE_DICT"
    )
    accelerator = Accelerator(cpu=True, mixed_precision="no", fsdp_plugin=plugin)
    state = AcceleratorState()
    state.distributed_type = DistributedType.FSDP
    state.fsdp_plugin = plugin
    PartialState._shared_state["distributed_type"] = DistributedType.FSDP
    return accelerator


def full(model):
    return {k: v.tolist() for k, v in model.state_dict().items()}


if __name__ == "__main__":
    trainer_module.build_accelerator = fsdp_on_cpu
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    rank = int(os.environ["RANK"])

    def run(loss, data, path, cfg, **kw):
        tr = Trainer(LossFunction(make_model(seed=rank), loss), data, root / path, cfg, **kw)
        return tr, tr.fit()

    cfg = fast_config(steps=6, batch_size=2, grad_accum=2, ema_decay=0.9, distributed="fsdp")
    accum, _ = run(mse_loss, RegressionData(48), "accum", cfg)

    def stop_early(trainer, step, record):
        if step == 2:
            trainer.request_stop()

    rcfg = fast_config(steps=8, batch_size=4, ema_decay=0.9, distributed="fsdp", ckpt_every=0)
    data = RegressionData(40)
    ref, _ = run(noisy_loss, data, "ref", rcfg)
    _, stopped = run(noisy_loss, data, "resumed", rcfg, on_step=stop_early)
    torch.manual_seed(99 + rank)
    resumed, result = run(noisy_loss, data, "resumed", rcfg)

    def eval_fn(model, step):
        return {"w0": float(model.weight[0, 0]), "b": float(model.bias[0])}

    pcfg = fast_config(steps=3, batch_size=4, eval_every=1, distributed="fsdp")
    plain, plain_result = run(mse_loss, RegressionData(48), "plain", pcfg, eval_fn=eval_fn)

    def scaled(scale):
        return lambda model, c: build_adamw(model, c, lr_scales={"bias": scale})

    gcfg = fast_config(steps=2, batch_size=4, distributed="fsdp")
    run(mse_loss, RegressionData(40), "groups", gcfg, optimizer_fn=scaled(0.1))
    try:
        more = fast_config(steps=4, batch_size=4, distributed="fsdp")
        run(mse_loss, RegressionData(40), "groups", more, optimizer_fn=scaled(0.5))
        refused = None
    except ValueError as exc:
        refused = str(exc)
    record = {
        "eval": plain_result.eval,
        "refused": refused,
        "sharded": [accum.sharded, type(accum.wrapped).__name__],
        "status": [stopped.status, stopped.step, result.status],
        "ema": [full(t.ema.model) for t in (accum, ref, resumed)],
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / f"rank{rank}.json").write_text(json.dumps(record))
