"""Camera-only PushT policies: interface, reproducibility, the agent model, hold's jitter."""

from __future__ import annotations

import numpy as np
import pytest

from sampo.control.pusht_policies import (
    CAMERA_POLICIES,
    HoldPolicy,
    PolicyConfig,
    agent_step,
    make_camera_policy,
)
from sampo.control.real_sim import make_env, physics_step, set_scene


@pytest.fixture(scope="module")
def frames():
    env = make_env(96)
    out = []
    for seed in range(3):
        obs, _ = env.reset(seed=seed)
        out.append(obs)
    return out


@pytest.mark.parametrize("name", CAMERA_POLICIES)
def test_every_policy_gives_bounded_chunks_reproducibly(name, frames):
    pol = make_camera_policy(name, PolicyConfig(chunk=5))
    runs = []
    for _ in range(2):
        pol.reset(7)
        runs.append([pol({"pixels": o["pixels"]}) for o in frames])
    for chunk in runs[0]:
        assert chunk.shape == (5, 2) and chunk.dtype == np.float32
        assert np.all((chunk >= 0) & (chunk <= 512))
    np.testing.assert_array_equal(np.stack(runs[0]), np.stack(runs[1]))
    # the agent position, where given, replaces the detected one
    moved = {"pixels": frames[0]["pixels"], "agent_pos": frames[0]["agent_pos"] + 40.0}
    pol.reset(7)
    assert not np.allclose(pol(moved), runs[0][0])


def test_policies_differ_by_seed_and_refuse_bad_observations(frames):
    pol = make_camera_policy("random")
    pol.reset(1)
    a = pol({"pixels": frames[0]["pixels"]})
    pol.reset(2)
    assert not np.allclose(a, pol({"pixels": frames[0]["pixels"]}))
    with pytest.raises(ValueError, match="'pixels'"):
        pol({"image": frames[0]["pixels"]})
    with pytest.raises(ValueError, match="not finite"):
        pol({"pixels": frames[0]["pixels"], "agent_pos": np.array([np.nan, 1.0])})
    with pytest.raises(ValueError, match="unknown PushT policy"):
        make_camera_policy("oracle")
    with pytest.raises(ValueError, match="chunk"):
        make_camera_policy("hold", PolicyConfig(chunk=0))


def test_agent_model_is_gym_pushts_controller_bit_for_bit():
    env = make_env(96, "state")
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    p, v = np.array(env.agent.position), np.zeros(2)
    for _ in range(30):
        target = np.clip(p + rng.normal(0, 80, 2), 0, 512)
        p, v = agent_step(p, v, target)
        env.step(target)
        np.testing.assert_array_equal(p, np.array(env.agent.position))


def test_physics_step_is_gym_pushts_step():
    a, b = make_env(96, "state"), make_env(96, "state")
    a.reset(seed=5), b.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(20):
        target = np.array(a.block.position) + rng.normal(0, 30, 2)
        a.step(target)
        physics_step(b, target)
    assert np.array_equal(np.array(a.block.position), np.array(b.block.position))
    assert a.block.angle == b.block.angle and a.n_contact_points == b.n_contact_points


def test_hold_stays_put_with_the_jitter_it_is_given():
    env = make_env(96)
    set_scene(env, np.array([120.0, 380.0]), np.array([300.0, 200.0, 0.5]))
    obs = env.get_obs()
    exact = HoldPolicy(jitter=0.0, cfg=PolicyConfig(chunk=50))
    exact.reset(0)
    still = exact({"pixels": obs["pixels"], "agent_pos": obs["agent_pos"]})
    np.testing.assert_allclose(still, np.repeat(obs["agent_pos"][None], 50, 0), atol=1e-4)
    noisy = HoldPolicy(jitter=1.5, cfg=PolicyConfig(chunk=400))
    noisy.reset(0)
    chunk = noisy({"pixels": obs["pixels"], "agent_pos": obs["agent_pos"]})
    dev = chunk - obs["agent_pos"]
    assert abs(dev.std() - 1.5) < 0.15 and np.abs(dev.mean(0)).max() < 0.3
    assert np.all(dev != 0)  # a real controller's command is never exactly the no-op
    # from the camera alone the anchor is the detected agent (within the detector's error)
    cam = HoldPolicy(jitter=0.0)
    cam.reset(0)
    assert np.abs(cam({"pixels": obs["pixels"]}) - obs["agent_pos"]).max() < 2.0
    with pytest.raises(ValueError, match="jitter"):
        HoldPolicy(jitter=-1.0)
