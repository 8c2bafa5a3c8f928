"""The periodic held-out checks report the task heads' errors on the one-step predictions: the
reward MSE and success accuracy / cross-entropy against the stored labels, and the
proprioception error in the stored state's units (the head's normalisation undone)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sampo.data.state import StateNormalizer
from sampo.data.store import EpisodeStore
from sampo.data.windows import WindowDataset
from sampo.world.checks import WorldEval
from tests.helpers.task_world import task_model, write_task_store
from tests.helpers.tiny_world import tiny_tokenizer


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    store = EpisodeStore.open(write_task_store(tmp_path_factory.mktemp("heads") / "data"))
    windows = WindowDataset(store, "test", 2, 1)
    items = [windows[i] for i in range(len(windows))]
    labels = {k: torch.stack([it[k] for it in items]) for k in ("rewards", "success", "state")}
    return store, len(windows), labels


def test_head_errors_equal_the_errors_of_the_heads_outputs(setup, monkeypatch):
    store, n, lab = setup
    model = task_model()
    norm = StateNormalizer.from_store(store, "train")
    truth_r, truth_s, truth_q = lab["rewards"][:, 1], lab["success"][:, 1], lab["state"][:, 2]
    checks = WorldEval(store, tiny_tokenizer(), "test", 2, 1, clips=n)
    m = checks.eval_fn(model, 0)
    for key in ("val_reward_mse", "val_success_acc", "val_success_bce", "val_proprio_err"):
        assert np.isfinite(m[key]), key
    assert 0.0 <= m["val_success_acc"] <= 1.0
    # heads that output the labels (in their own units) score perfectly
    state = norm.normalize(truth_q)[:, None]  # heads see (N, H = 1, ...)
    monkeypatch.setattr(model.heads.reward, "forward", lambda z: truth_r[:, None].clone())
    monkeypatch.setattr(model.heads.success, "forward", lambda z: (truth_s[:, None] * 2 - 1) * 30.0)
    monkeypatch.setattr(model.heads.proprio, "forward", lambda z, h, a: state.clone())
    m = checks.eval_fn(model, 0)
    assert m["val_reward_mse"] == pytest.approx(0.0, abs=1e-10)
    assert m["val_success_acc"] == 1.0 and m["val_success_bce"] < 1e-5
    assert m["val_proprio_err"] == pytest.approx(0.0, abs=1e-4)
    # a head that always says "the mean state" is off by the distance to it, in stored units
    monkeypatch.setattr(model.heads.proprio, "forward", lambda z, h, a: torch.zeros(n, 1, 2))
    m = checks.eval_fn(model, 0)
    want = (truth_q - torch.from_numpy(norm.mean)).norm(dim=-1).mean()
    assert m["val_proprio_err"] == pytest.approx(float(want), rel=1e-5)
    assert m["val_proprio_err"] > 1.0  # pixels of the 64-px square's centre, not unit scale
