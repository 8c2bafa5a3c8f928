"""The VP² predictor adapter: the benchmark's batch in, ``{"rgb": (N, horizon, H, W, C)}`` out,
equal to a direct rollout of the same context and actions."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sampo.control.vp2 import VP2Predictor
from sampo.data.actions import ActionNormalizer
from sampo.world.rollout import rollout
from tests.helpers.task_world import tiny_world
from tests.helpers.tiny_world import tiny_model


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return tiny_world(tmp_path_factory.mktemp("world"))


def _batch(store, n=3, n_ctx=3, horizon=4):
    eps = [store.episode(i) for i in range(n)]
    video = np.stack([np.array(e.frames[:n_ctx]) for e in eps]).astype(np.float32) / 255.0
    rng = np.random.default_rng(0)
    plan = rng.uniform(-2, 2, size=(n, horizon, 2)).astype(np.float32)
    actions = np.concatenate([np.stack([np.array(e.actions[: n_ctx - 1]) for e in eps]), plan], 1)
    return {"video": video, "actions": actions}


def test_vp2_adapter_shapes_and_equality_with_a_direct_rollout(world):
    model, tok, store = world
    norm = ActionNormalizer.from_meta(store.meta)
    pred = VP2Predictor(model, tok, norm, num_context=2, seed=5)
    assert pred.base_prediction_modality == "rgb" and pred.num_context == 2
    batch = _batch(store)
    out = pred(batch)
    assert set(out) == {"rgb"} and out["rgb"].shape == (3, 4, 64, 64, 3)
    assert out["rgb"].dtype == np.float32 and out["rgb"].min() >= 0 and out["rgb"].max() <= 1
    # the last num_context frames, the action between them, then the plan
    frames = np.rint(batch["video"][:, 1:3] * 255).astype(np.uint8)
    res = rollout(
        model, frames, torch.from_numpy(norm.center(batch["actions"][:, 2:])),
        context_actions=torch.from_numpy(norm.center(batch["actions"][:, 1:2])),
        tokenizer=tok, seed=5,
    )  # fmt: skip
    np.testing.assert_allclose(out["rgb"], res.frames.permute(0, 1, 3, 4, 2).numpy(), atol=1e-6)
    # the prediction follows the actions
    other = dict(batch, actions=batch["actions"].copy())
    other["actions"][:, 2:] *= -1
    assert not np.allclose(pred(other)["rgb"], out["rgb"])


def test_vp2_adapter_errors(world):
    model, tok, store = world
    pred = VP2Predictor(model, tok, ActionNormalizer.from_meta(store.meta))
    batch = _batch(store)
    with pytest.raises(ValueError, match="'video' and 'actions'"):
        pred({"video": batch["video"]})
    with pytest.raises(ValueError, match=r"batch\['video'\]: values"):
        pred(dict(batch, video=batch["video"] * 2))
    with pytest.raises(ValueError, match=r"batch\['actions'\]"):
        pred(dict(batch, actions=batch["actions"][:, :2]))
    with pytest.raises(ValueError, match="num_context"):
        VP2Predictor(model, tok, num_context=4)(batch)
    with pytest.raises(ValueError, match="action-free"):
        VP2Predictor(tiny_model("action_conditioned=false"), tok)
