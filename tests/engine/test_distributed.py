"""Two processes on CPU (gloo, via torchrun) on Accelerate's DDP: the ranks stay in sync, the
data is sharded, two processes train the same weights as one process on the same global batch
(also with gradient accumulation and EMA), and a resumed 2-process run is exact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from sampo.engine import LossFunction, Trainer
from sampo.engine import checkpoint as ckpt
from tests.engine.dist_worker import TwoHeads
from tests.engine.train_toy import (
    RegressionData,
    fast_config,
    make_model,
    mse_loss,
    train_losses,
)


def _close(model, saved, atol=1e-6):
    for k, v in model.state_dict().items():
        assert torch.allclose(v, torch.tensor(saved[k]), atol=atol), k


@pytest.mark.slow
def test_two_ranks_stay_in_sync_and_split_the_epoch(tmp_path):
    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "out"
    run = tmp_path / "main"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "tests.engine.dist_worker", str(tmp_path), str(out)]
    path = os.pathsep.join([str(root / "src"), str(root)])  # this checkout's sampo
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path}
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]
    assert [r["world_size"] for r in ranks] == [2, 2]
    assert [r["wrapped"] for r in ranks] == ["DistributedDataParallel"] * 2  # Accelerate's DDP
    assert all(r["status"] == ["completed", "interrupted", "completed"] for r in ranks)

    # in sync: both ranks end with bit-identical parameters (they started from different ones)
    for key in ("params", "sparse_params", "accum_params", "accum_ema", "resumed_params"):
        assert ranks[0][key] == ranks[1][key], key

    # sharded, not duplicated: disjoint samples that together are the whole epoch
    seen = [{i for batch in r["indices"] for i in batch} for r in ranks]
    assert all(len(r["indices"]) == 6 and all(len(b) == 4 for b in r["indices"]) for r in ranks)
    assert seen[0].isdisjoint(seen[1]) and seen[0] | seen[1] == set(range(48))

    # the 2 x 4 run is the 1 x 8 run: same samples per step, gradients averaged by DDP
    single = make_model()
    cfg = fast_config(steps=6, batch_size=8)
    Trainer(LossFunction(single, mse_loss), RegressionData(48), tmp_path / "single", cfg).fit()
    _close(single, ranks[0]["params"])
    dist_losses, single_losses = train_losses(run), train_losses(tmp_path / "single")
    assert sorted(dist_losses) == list(range(1, 7))
    for step, loss in single_losses.items():
        assert dist_losses[step] == pytest.approx(loss, rel=1e-5)

    # 2 ranks x 2 micro-batches of 2 (the first without synchronisation) = 1 x 8, EMA included
    cfg = fast_config(steps=6, batch_size=8, ema_decay=0.9)
    trainer = Trainer(
        LossFunction(make_model(), mse_loss), RegressionData(48), tmp_path / "s8", cfg
    )
    trainer.fit()
    _close(trainer.model, ranks[0]["accum_params"])
    _close(trainer.ema.model, ranks[0]["accum_ema"])

    # one writer: complete checkpoints holding the RNG state of both ranks
    names = [p.name for p in ckpt.list_checkpoints(run / "checkpoints")]
    assert names == ["step_0000003", "step_0000006"]
    for path in (run / "checkpoints" / "step_0000006", run / "final"):
        assert ckpt.verify_checkpoint(path) is None
        assert len(ckpt.load_torch(path, "rng.pt")) == 2
        assert ckpt.read_state(path)["world_size"] == 2

    # a head with a gradient on one rank only: averaged as zero elsewhere, ranks agree; a head
    # with a gradient on no rank is left alone (no update, no weight decay), as in one process
    init = TwoHeads(seed=0)
    assert ranks[0]["sparse_params"]["b.weight"] != init.b.weight.tolist()
    assert ranks[0]["sparse_params"]["c.weight"] == init.c.weight.tolist()

    # a distributed run stopped by a hook stops on every rank after the same step, and its
    # resumed continuation reproduces the uninterrupted run exactly (noise, accumulation, EMA)
    assert [r["stopped_at"] for r in ranks] == [3, 3]  # requested at 2, seen at the next step
    assert train_losses(tmp_path / "resumed") == train_losses(tmp_path / "ref")
    assert sorted(train_losses(tmp_path / "ref")) == list(range(1, 9))
    assert ranks[0]["resumed_params"] == ranks[0]["ref_params"]
    assert ranks[0]["resumed_ema"] == ranks[0]["ref_ema"]

    # under a time budget every rank follows rank 0's clock: same LRs, same last step
    assert [r["budget"] for r in ranks] == [["completed", 15, True]] * 2
    assert ranks[0]["budget_params"] == ranks[1]["budget_params"]


@pytest.mark.slow
def test_fsdp_trains_what_one_process_trains_and_resumes_exactly(tmp_path):
    """train.distributed=fsdp through Accelerate's FSDP2 path, run on the CPU (see fsdp_worker):
    sharded training with accumulation and EMA gives the single-process weights, a stopped and
    resumed run is exact, its checkpoints are plain full weights, and a resume at other relative
    optimiser-group rates is refused."""
    root = Path(__file__).resolve().parents[2]
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2"]
    cmd += ["-m", "tests.engine.fsdp_worker", str(tmp_path), str(out)]
    path = os.pathsep.join([str(root / "src"), str(root)])
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": path}
    proc = subprocess.run(cmd, cwd=root, env=env, capture_output=True, text=True, timeout=240)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    ranks = [json.loads((out / f"rank{r}.json").read_text()) for r in range(2)]
    assert ranks[0]["sharded"] == [True, "FSDPLossFunction"]  # the objective, fully_shard-ed
    assert ranks[0]["status"] == ["interrupted", 3, "completed"]
    assert ranks[0]["ema"] == ranks[1]["ema"]

    def saved(run, ema=False):
        return ckpt.load_weights(make_model(seed=5), tmp_path / run / "final", ema=ema)

    cfg = fast_config(steps=6, batch_size=8, ema_decay=0.9)
    single = Trainer(LossFunction(make_model(), mse_loss), RegressionData(48), tmp_path / "s", cfg)
    single.fit()
    _close(single.model, {k: v.tolist() for k, v in saved("accum").state_dict().items()})
    _close(single.ema.model, ranks[0]["ema"][0])
    assert train_losses(tmp_path / "resumed") == train_losses(tmp_path / "ref")
    for ema in (False, True):
        a, b = saved("ref", ema).state_dict(), saved("resumed", ema).state_dict()
        assert all(torch.equal(a[k], b[k]) for k in a)
    assert ranks[0]["ema"][1] == ranks[0]["ema"][2]
    assert ckpt.read_state(tmp_path / "ref" / "final")["distributed"] == "fsdp"
    # without EMA, evaluation sees the weights gathered from the shards (the last evaluation
    # is at the last step, so it sees the final weights)
    final = saved("plain").requires_grad_(False)
    assert ranks[0]["eval"] == {"w0": pytest.approx(float(final.weight[0, 0]), abs=1e-7),
                                "b": pytest.approx(float(final.bias[0]), abs=1e-7)}  # fmt: skip
    assert ranks[1]["eval"] == {}  # evaluation runs on the main process
    # the sharded optimiser's saved groups keep their rates: a resume at another relative
    # rate (e.g. a changed model.head_lr_scale) is refused on every rank, as in one process
    # (tests/world/test_train_heads.py)
    saved_groups = ckpt.load_torch(tmp_path / "groups" / "final", "optimizer.pt")
    rates = [g["initial_lr"] for g in saved_groups["optimizer"]["param_groups"]]
    assert rates == pytest.approx([fast_config().lr, 0.1 * fast_config().lr])
    for rank in ranks:
        assert "train at rates [1.0, 0.1]" in (rank["refused"] or "resumed"), rank["refused"]
    # the optimiser state of an FSDP run is keyed by name: a DDP resume is refused, by name
    more = fast_config(steps=10, batch_size=4, ema_decay=0.9)
    with pytest.raises(ValueError, match="saved with train.distributed=fsdp"):
        Trainer(LossFunction(make_model(), mse_loss), RegressionData(40), tmp_path / "ref",
                more).fit()  # fmt: skip
