"""One rank of the 2-process test: ``torchrun --nproc_per_node 2 -m tests.engine.dist_worker``.

Writes ``OUT/rank<r>.json`` with, for three runs in RUN_ROOT:

* ``main``: the sample indices this rank trained on and its final parameters (each rank starts
  from a different initialisation: rank 0's must be broadcast);
* ``sparse``: final parameters of a model whose second head gets a gradient only on the ranks
  whose batch starts with an even index (ranks must still agree and not hang);
* ``resumed``: the ``main`` run interrupted after step 2 and resumed (its log is compared);
* ``budget``: a run under a time budget whose ranks' clocks disagree (rank 0's one counts).
"""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import torch
from torch import nn

from sampo.engine import Trainer
from tests.engine.train_toy import RegressionData, fast_config, make_model, mse_loss


class TwoHeads(nn.Module):
    def __init__(self, seed: int) -> None:
        super().__init__()
        torch.manual_seed(seed)
        self.a, self.b = nn.Linear(4, 1), nn.Linear(4, 1)


def sparse_loss(model, batch, state):
    pred = model.a(batch["x"]).squeeze(-1)
    if int(batch["index"][0]) % 2 == 0:  # differs between ranks
        pred = pred + model.b(batch["x"]).squeeze(-1)
    loss = (pred - batch["y"]).square().mean()
    return loss, {}


def params(model):
    return {k: v.tolist() for k, v in model.state_dict().items()}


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

    main = Trainer(make_model(seed=rank), recording_loss, data, root / "main", cfg)
    result = main.fit()

    sparse = Trainer(TwoHeads(seed=rank), sparse_loss, data, root / "sparse", cfg)
    sparse.fit()

    def stop_early(trainer, step, record):
        if step == 2:
            trainer.request_stop()

    first = Trainer(
        make_model(seed=rank), mse_loss, data, root / "resumed", cfg, on_step=stop_early
    )
    stopped = first.fit()
    resumed = Trainer(make_model(seed=rank + 10), mse_loss, data, root / "resumed", cfg).fit()

    now = [0.0]

    def ticking_loss(model, batch, state):
        now[0] += 1.0 if rank == 0 else 7.0  # rank 0: 1 s per step; rank 1's clock runs fast
        return mse_loss(model, batch, state)

    budget_cfg = fast_config(steps=1000, batch_size=4, time_budget_minutes=0.25)  # 15 s
    budget = Trainer(make_model(seed=rank), ticking_loss, data, root / "budget", budget_cfg)
    budget.clock = lambda: now[0]
    budgeted = budget.fit()

    record = {
        "rank": rank,
        "world_size": main.world_size,
        "status": [result.status, stopped.status, resumed.status],
        "stopped_at": stopped.step,
        "indices": seen,
        "params": params(main.model),
        "sparse_params": params(sparse.model),
        "budget": [budgeted.status, budgeted.step, budgeted.time_budget_bound],
        "budget_params": params(budget.model),
    }
    out.mkdir(parents=True, exist_ok=True)
    (out / f"rank{rank}.json").write_text(json.dumps(record))
