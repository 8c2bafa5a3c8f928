"""Two processes on CPU (gloo, via torchrun): ranks stay in sync and the data is sharded."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sampo.engine import Trainer
from sampo.engine import checkpoint as ckpt
from tests.engine.dist_worker import TwoHeads
from tests.engine.train_toy import (
    RegressionData,
    fast_config,
    make_model,
    mse_loss,
    train_losses,
)


@pytest.mark.slow
def test_two_ranks_stay_in_sync_and_split_the_epoch(tmp_path):
    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "out"
    run = tmp_path / "main"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "tests.engine.dist_worker", str(tmp_path), str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(root)}
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=180)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]
    assert [r["world_size"] for r in ranks] == [2, 2]
    assert all(r["status"] == ["completed", "interrupted", "completed"] for r in ranks)

    # in sync: both ranks end with bit-identical parameters (they started from different ones)
    assert ranks[0]["params"] == ranks[1]["params"]

    # sharded, not duplicated: disjoint samples that together are the whole epoch
    seen = [{i for batch in r["indices"] for i in batch} for r in ranks]
    assert all(len(r["indices"]) == 6 and all(len(b) == 4 for b in r["indices"]) for r in ranks)
    assert seen[0].isdisjoint(seen[1]) and seen[0] | seen[1] == set(range(48))

    # the 2 x 4 run is the 1 x 8 run: same samples per step, gradients averaged by all-reduce
    single = make_model()
    cfg = fast_config(steps=6, batch_size=8)
    Trainer(single, mse_loss, RegressionData(48), tmp_path / "single", cfg).fit()
    for k, v in single.state_dict().items():
        assert torch.allclose(v, torch.tensor(ranks[0]["params"][k]), atol=1e-6), k
    dist_losses, single_losses = train_losses(run), train_losses(tmp_path / "single")
    assert sorted(dist_losses) == list(range(1, 7))
    for step, loss in single_losses.items():
        assert dist_losses[step] == pytest.approx(loss, rel=1e-5)

    # one writer: complete checkpoints holding the RNG state of both ranks
    names = [p.name for p in ckpt.list_checkpoints(run / "checkpoints")]
    assert names == ["step_0000003", "step_0000006"]
    for path in (run / "checkpoints" / "step_0000006", run / "final"):
        assert ckpt.verify_checkpoint(path) is None
        assert len(ckpt.load_torch(path, "rng.pt")) == 2
        assert ckpt.read_state(path)["world_size"] == 2

    # a head that gets a gradient on one rank only: averaged as zero elsewhere, ranks agree
    assert ranks[0]["sparse_params"] == ranks[1]["sparse_params"]
    init_b = TwoHeads(seed=0).b.weight.tolist()
    assert ranks[0]["sparse_params"]["b.weight"] != init_b

    # a distributed run stopped by a hook stops on every rank after the same step, and its
    # resumed continuation reproduces the uninterrupted run exactly
    assert [r["stopped_at"] for r in ranks] == [3, 3]  # requested at 2, seen at the next all-reduce
    assert train_losses(tmp_path / "resumed") == dist_losses

    # under a time budget every rank follows rank 0's clock: same LRs, same last step
    assert [r["budget"] for r in ranks] == [["completed", 15, True]] * 2
    assert ranks[0]["budget_params"] == ranks[1]["budget_params"]
