"""One rank of the 2-process test: ``torchrun --nproc_per_node 2 -m tests.engine.dist_worker``.

Writes ``OUT/rank<r>.json`` with, for the runs in RUN_ROOT:

* ``main``: the sample indices this rank trained on and its final parameters (each rank starts
  from a different initialisation: rank 0's must be broadcast);
* ``sparse``: final parameters of a model whose second head gets a gradient only on the ranks
  whose batch starts with an even index and whose third head never gets one (ranks must still
  agree and not hang; the third head stays as it was);
* ``accum``: gradient accumulation (2 micro-batches of 2, the first under ``no_sync``) with EMA:
  final weights and EMA weights, to compare with one process on batches of 8;
* ``ref`` / ``resumed``: a run with noise, accumulation and EMA, uninterrupted, and the same run
  stopped by a hook after step 2 and resumed (its log and weights are compared);
* ``budget``: a run under a time budget whose ranks' clocks disagree (rank 0's one counts).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch
from torch import nn

from sampo.engine import LossFunction, Trainer
from tests.engine.train_toy import (
    RegressionData,
    fast_config,
    make_model,
    mse_loss,
    noisy_loss,
    resumable_config,
)


class TwoHeads(nn.Module):
    def __init__(self, seed: int) -> None:
        super().__init__()
        torch.manual_seed(seed)
        self.a, self.b, self.c = nn.Linear(4, 1), nn.Linear(4, 1), nn.Linear(4, 1)


def sparse_loss(model, batch, state):
    pred = model.a(batch["x"]).squeeze(-1)
    if int(batch["index"][0]) % 2 == 0:  # differs between ranks
        pred = pred + model.b(batch["x"]).squeeze(-1)
    loss = (pred - batch["y"]).square().mean()
    return loss, {}


def params(model):
    return {k: v.tolist() for k, v in model.state_dict().items()}


def run(model, loss, data, path, cfg, **kw):
    trainer = Trainer(LossFunction(model, loss), data, path, cfg, **kw)
    return trainer, trainer.fit()


if __name__ == "__main__":
    root, out = Path(sys.argv[1]), Path(sys.argv[2])
    rank = int(os.environ["RANK"])  # set by torchrun
    data = RegressionData(48)
    # 48 samples, 4 per rank per step, 2 ranks: 6 steps are exactly one epoch
    cfg = fast_config(steps=6, batch_size=4, ckpt_every=3)
    seen: list[list[int]] = []

    def recording_loss(model, batch, state):
        seen.append(batch["index"].tolist())
        return mse_loss(model, batch, state)

    main, result = run(make_model(seed=rank), recording_loss, data, root / "main", cfg)
    sparse, _ = run(TwoHeads(seed=rank), sparse_loss, data, root / "sparse", cfg)
    accum_cfg = fast_config(steps=6, batch_size=2, grad_accum=2, ema_decay=0.9)
    accum, _ = run(make_model(seed=rank), mse_loss, data, root / "accum", accum_cfg)

    def stop_early(trainer, step, record):
        if step == 2:
            trainer.request_stop()

    # 40 samples, 8 per step: the runs cross an epoch boundary after step 5
    noisy_data = RegressionData(40)
    rcfg = resumable_config(steps=8, batch_size=2, ckpt_every=0)
    ref, _ = run(make_model(seed=rank), noisy_loss, noisy_data, root / "ref", rcfg)
    _, stopped = run(
        make_model(seed=rank), noisy_loss, noisy_data, root / "resumed", rcfg, on_step=stop_early
    )
    torch.manual_seed(1234 + rank)  # a resume must not depend on the global RNG state before it
    resumed, resumed_result = run(
        make_model(seed=rank + 10), noisy_loss, noisy_data, root / "resumed", rcfg
    )

    now = [0.0]

    def ticking_loss(model, batch, state):
        now[0] += 1.0 if rank == 0 else 7.0  # rank 0: 1 s per step; rank 1's clock runs fast
        return mse_loss(model, batch, state)

    budget_cfg = fast_config(steps=1000, batch_size=4, time_budget_minutes=0.25)  # 15 s
    budget = Trainer(
        LossFunction(make_model(seed=rank), ticking_loss), data, root / "budget", budget_cfg
    )
    budget.clock = lambda: now[0]
    budgeted = budget.fit()

    record = {
        "rank": rank,
        "world_size": main.world_size,
        "wrapped": type(main.wrapped).__name__,
        "status": [result.status, stopped.status, resumed_result.status],
        "stopped_at": stopped.step,
        "indices": seen,
        "params": params(main.model),
        "sparse_params": params(sparse.model),
        "accum_params": params(accum.model),
        "accum_ema": params(accum.ema.model),
        "ref_params": params(ref.model),
        "ref_ema": params(ref.ema.model),
        "resumed_params": params(resumed.model),
        "resumed_ema": params(resumed.ema.model),
        "budget": [budgeted.status, budgeted.step, budgeted.time_budget_bound],
        "budget_params": params(budget.model),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / f"rank{rank}.json").write_text(json.dumps(record))
