"""The multi-scale temporal planner (eq. 5-8): causal in frames and actions, never sees the
current action, one state per scale (or one shared state), and an incremental key/value cache
that equals the full recomputation."""

import pytest
import torch

from tests.world.testkit import actions, perturb, pyramid, tiny_model

T = 6


def _states(model, lat, act):
    with torch.no_grad():
        return torch.stack(model.predict_states(lat, act), dim=2)  # (B, T, S, D)


@pytest.mark.parametrize("planner", ["multi", "single"])
@pytest.mark.parametrize("rope", ["pc", "scale_index", "none"])
def test_planner_is_causal_in_frames_and_actions(planner, rope):
    model = perturb(tiny_model(planner=planner, rope=rope, max_history=T)).eval()
    lat, act = pyramid(2, T, seed=1), actions(2, T - 1)
    base = _states(model, lat, act)  # entry t is h_{t+1}
    for k in (1, 3):
        lat_k = [z.clone() for z in lat]
        for z in lat_k:
            z[:, k] += torch.randn_like(z[:, k])
        changed = _states(model, lat_k, act)
        # frame k changes no state before h_{k+1}, and does change h_{k+1}
        assert torch.equal(changed[:, :k], base[:, :k])
        assert (changed[:, k] - base[:, k]).abs().max() > 1e-4

        act_k = act.clone()
        act_k[:, k] += 1.0
        changed = _states(model, lat, act_k)
        # action a_k enters no state up to h_{k+1} (the planner never sees the current action)
        assert torch.equal(changed[:, : k + 1], base[:, : k + 1])
        assert (changed[:, k + 1] - base[:, k + 1]).abs().max() > 1e-4


@pytest.mark.parametrize("planner", ["multi", "single"])
def test_incremental_cache_equals_full_recomputation(planner):
    model = perturb(tiny_model(planner=planner, max_history=3)).eval()  # window < T
    lat, act = pyramid(2, T, seed=2), actions(2, T - 1)
    with torch.no_grad():
        full = model.planner(lat, act)
        cache = model.init_cache()
        for t in range(T):
            prev = None if t == 0 else act[:, t - 1]
            states, cache = model.planner.step(cache, [z[:, t] for z in lat], prev)
            for h, f in zip(states, full):
                assert torch.allclose(h, f[:, t], atol=1e-5, rtol=0)
        assert cache.frames == 3 and cache.layers[0][0].shape[2] == 3 * model.planner.block_len


def test_multi_planner_has_a_state_per_scale_single_shares_one():
    lat, act = pyramid(2, 3, seed=3), actions(2, 2)
    multi = _states(perturb(tiny_model(planner="multi")).eval(), lat, act)
    single = _states(perturb(tiny_model(planner="single")).eval(), lat, act)
    assert (multi[:, :, 0] - multi[:, :, -1]).abs().max() > 1e-3
    for s in range(1, single.shape[2]):
        assert torch.equal(single[:, :, s], single[:, :, 0])


@pytest.mark.parametrize("depth", [1, 2])
def test_sliding_window_forgets_frames_older_than_its_receptive_field(depth):
    # Each layer attends to max_history frames, so through `depth` layers frame 0 reaches the
    # states h_1 .. h_{1 + depth (max_history - 1)} and no later one.
    model = perturb(tiny_model(max_history=2, planner_depth=depth)).eval()
    reach = depth * (2 - 1) + 1  # entries 0 .. reach-1 may depend on frame 0
    lat, act = pyramid(1, reach + 2, seed=4), actions(1, reach + 1)
    base = _states(model, lat, act)
    lat0 = [z.clone() for z in lat]
    for z in lat0:
        z[:, 0] += 5.0
    changed = _states(model, lat0, act)
    assert (changed[:, reach - 1] - base[:, reach - 1]).abs().max() > 1e-4  # still in reach
    assert torch.equal(changed[:, reach:], base[:, reach:])  # ... but not later
