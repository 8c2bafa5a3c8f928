"""The task heads of section III-F in ``sampo train``: the reward and success heads learn the
stored rewards and success flags, the proprioception head the stored state normalised by the
train split's statistics; a head whose labels the dataset lacks is refused."""

from __future__ import annotations

import json
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml

from sampo.core.config import ConfigError
from sampo.data.state import StateNormalizer
from sampo.data.store import EpisodeStore
from sampo.data.windows import WindowDataset
from sampo.world.train import WorldObjective, load_world_config, train_world_model
from tests.helpers.task_world import write_task_store
from tests.helpers.tiny_world import TINY_MODEL, tiny_model, tiny_tokenizer, write_square_store

HEADS = ["model.reward_head=true", "model.success_head=true", "model.proprio_dim=2"]
TINY = [f"model.{o}" for o in TINY_MODEL] + [
    "train.steps=3", "train.batch_size=2", "train.warmup_steps=1", "train.log_every=1",
    "train.eval_every=0", "train.sample_every=0", "train.tensorboard=false",
    "train.progress=false", "train.precision=fp32", "data.context=2", "data.horizon=2",
    "data.eval_clips=0",
]  # fmt: skip


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    root = tmp_path_factory.mktemp("heads")
    write_task_store(root / "task")
    write_square_store(root / "plain", episodes=3, length=10)
    tiny_tokenizer().save_pretrained(root / "tok")
    return root


def test_heads_train_on_their_labels_and_the_run_records_the_state_statistics(world):
    cfg = load_world_config(None, [*TINY, *HEADS])
    res = train_world_model(world / "task", world / "run", world / "tok", cfg)
    assert res.status == "completed"
    rows = [json.loads(x) for x in (world / "run" / "log.jsonl").read_text().splitlines()]
    train = [r for r in rows if r.get("kind") == "train"]
    assert train and all(r["reward"] > 0 and r["success"] > 0 and r["proprio"] > 0 for r in train)
    saved = yaml.safe_load((world / "run" / "config.yaml").read_text())["state_norm"]
    want = StateNormalizer.from_store(EpisodeStore.open(world / "task"), "train")
    np.testing.assert_allclose(saved["mean"], want.mean, rtol=1e-6)
    np.testing.assert_allclose(saved["std"], want.std, rtol=1e-6)


def test_the_heads_train_at_their_own_fraction_of_the_learning_rate(world):
    """``model.head_lr_scale`` (ours): every head parameter, and only those, sits in an optimiser
    group at scale * train.lr (the reward head's encoder died at the full rate of a long run)."""
    from sampo.engine import checkpoint as ckpt

    cfg = load_world_config(None, [*TINY, *HEADS, "train.lr=0.004", "model.head_lr_scale=0.25"])
    train_world_model(world / "task", world / "run-lr", world / "tok", cfg)
    last = world / "run-lr" / "final"  # the finished run's checkpoint
    saved = ckpt.load_torch(last, "optimizer.pt")["optimizer"]
    model = tiny_model(*[h.removeprefix("model.") for h in HEADS])
    heads = sorted(tuple(p.shape) for n, p in model.named_parameters() if n.startswith("heads."))
    others = sorted(
        tuple(p.shape) for n, p in model.named_parameters() if not n.startswith("heads.")
    )
    by_rate = {}
    for g in saved["param_groups"]:  # a saved group holds ids; their Adam moments give the shapes
        shapes = [tuple(saved["state"][i]["exp_avg"].shape) for i in g["params"]]
        by_rate.setdefault(round(g["initial_lr"], 9), []).extend(shapes)
    assert sorted(by_rate) == [0.001, 0.004]
    assert sorted(by_rate[0.001]) == heads and sorted(by_rate[0.004]) == others


def test_a_run_begun_at_other_head_rates_resumes_only_with_them(world):
    """Optimiser groups differ when the heads' rate scale changes (e.g. a run begun before
    ``head_lr_scale`` existed, at scale 1). Resumed automatically, any changed setting is refused
    by the config check (naming the key); continued from an explicit checkpoint
    (``train.resume=PATH``, which skips that check), the optimiser state itself refuses, with the
    fix in the message, and the run's own scale continues it."""
    run = world / "run-old"
    old = load_world_config(None, [*TINY, *HEADS, "model.head_lr_scale=1"])
    train_world_model(world / "task", run, world / "tok", old)
    # a longer train.steps is refused too: it would stretch the cosine schedule half-way down
    longer_auto = load_world_config(None, [*TINY, *HEADS, "model.head_lr_scale=1", "train.steps=9"])
    with pytest.raises(ValueError, match=r"train\.steps: \d+ -> 9\).*resumed, not extended"):
        train_world_model(world / "task", run, world / "tok", longer_auto)
    with pytest.raises(ValueError, match=r"config\.yaml: .*model\.head_lr_scale: 1\.0 -> 0\.1"):
        train_world_model(
            world / "task", run, world / "tok", load_world_config(None, [*TINY, *HEADS])
        )
    longer = [*TINY, *HEADS, "train.steps=5", f"train.resume={run / 'final'}"]
    with pytest.raises(ValueError, match=r"optimizer\.pt: does not fit.*model\.head_lr_scale=1"):
        train_world_model(world / "task", run, world / "tok", load_world_config(None, longer))
    cfg = load_world_config(None, [*longer, "model.head_lr_scale=1"])
    assert train_world_model(world / "task", run, world / "tok", cfg).status == "completed"
    # same groups, other rates: loading would bring back the saved rates, so it is refused
    run2 = world / "run-rate"
    train_world_model(world / "task", run2, world / "tok", load_world_config(None, [*TINY, *HEADS]))
    other = [*TINY, *HEADS, "train.steps=7", "model.head_lr_scale=0.5"]
    cfg = load_world_config(None, [*other, f"train.resume={run2 / 'final'}"])
    with pytest.raises(ValueError, match=r"optimizer\.pt: the run's optimiser groups train at"):
        train_world_model(world / "task", run2, world / "tok", cfg)


def test_the_proprio_head_learns_the_normalised_state(world):
    store = EpisodeStore.open(world / "task")
    norm = StateNormalizer.from_store(store, "train")
    windows = WindowDataset(store, "train", 2, 2)
    batch = {
        k: torch.stack([windows[i][k] for i in range(4)]) for k in ("frames", "actions", "state")
    }
    with torch.no_grad():  # encode once: the loss reads cached latents like a latent-cache run
        batch["latents"] = (
            tiny_tokenizer().encode(batch.pop("frames").flatten(0, 1)).unflatten(0, (4, 4))
        )
    model = tiny_model("proprio_dim=2")
    seen = []
    orig = model.loss
    model.loss = lambda *a, **k: seen.append(k["state"]) or orig(*a, **k)
    objective = WorldObjective(model, tiny_tokenizer(), [1, 2, 4, 8], norm)
    opt = torch.optim.Adam(model.heads.parameters(), lr=1e-2)
    step = SimpleNamespace(schedule=SimpleNamespace(enabled=False))  # teacher-forced steps
    terms = []
    for _ in range(15):
        loss, parts = objective(batch, step)
        opt.zero_grad()
        loss.backward()
        opt.step()
        terms.append(float(parts["proprio"]))
    torch.testing.assert_close(
        seen[0], (batch["state"] - torch.from_numpy(norm.mean)) / torch.from_numpy(norm.std)
    )
    assert abs(float(seen[0].mean())) < 2.0 and terms[-1] < 0.5 * terms[0]


def test_a_head_without_labels_is_refused(world):
    for head, array in [("model.reward_head=true", "rewards"), ("model.proprio_dim=2", "state")]:
        cfg = load_world_config(None, [*TINY, head])
        with pytest.raises(ConfigError, match=f"no '{array}' array"):
            train_world_model(world / "plain", world / "x", world / "tok", cfg)
    cfg = load_world_config(None, [*TINY, "model.proprio_dim=3"])
    with pytest.raises(ConfigError, match="proprio_dim: 3, but the stored state .* has 2"):
        train_world_model(world / "task", world / "y", world / "tok", cfg)
