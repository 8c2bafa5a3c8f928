"""The colour-based PushT detector against gym-pusht's own state on frames it renders."""

from __future__ import annotations

import numpy as np
import pytest

from sampo.data.pusht_detect import detect, pixel_to_world, world_to_pixel
from sampo.data.pusht_policies import block_centroid


def _env(size: int):
    import gym_pusht  # noqa: F401
    import gymnasium as gym

    return gym.make(
        "gym_pusht/PushT-v0",
        obs_type="pixels_agent_pos",
        render_mode="rgb_array",
        observation_width=size,
        observation_height=size,
    ).unwrapped


def _place(u, agent, pose):
    u.reset(seed=0)
    u.agent.position = list(agent)
    u.block.angle = float(pose[2])
    u.block.position = list(pose[:2])
    u.space.step(u.dt)


def _truth(u):
    pose = np.array([*u.block.position, u.block.angle])
    return np.array(u.agent.position), block_centroid(pose), pose[2]


def _wrap_deg(a):
    return np.degrees(np.abs((a + np.pi) % (2 * np.pi) - np.pi))


def _random_states(size: int, n: int):
    """gym-pusht's random initial states, half of them after a few pushes (contacts)."""
    u, rng = _env(size), np.random.default_rng(1)
    frames, agent, block, angle = [], [], [], []
    for k in range(n):
        u.reset(seed=100 + k)
        for _ in range(int(rng.integers(0, 6)) * (k % 2)):
            u.step(np.array(u.block.position) + rng.normal(0, 30, 2))
        frames.append(u.get_obs()["pixels"])
        a, b, th = _truth(u)
        agent.append(a), block.append(b), angle.append(th)
    return np.stack(frames), np.array(agent), np.array(block), np.array(angle)


# (size, agent max, block p95, angle p95 in degrees): measured 200-state figures are in the
# module docstring; these bounds leave a margin over the 40 states tested here
TOLERANCE = [(96, 2.0, 2.5, 4.5), (64, 3.0, 3.5, 6.0)]


@pytest.mark.parametrize("size, agent_max, block_p95, angle_p95", TOLERANCE)
def test_recovers_agent_and_block_pose_from_rendered_frames(size, agent_max, block_p95, angle_p95):
    frames, agent, block, angle = _random_states(size, 40)
    d = detect(frames)
    assert d.agent_visible.all() and d.block_visible.all()
    ea = np.linalg.norm(d.agent - agent, axis=1)
    eb = np.linalg.norm(d.block - block, axis=1)
    eth = _wrap_deg(d.block_angle - angle)
    assert ea.max() < agent_max, ea.max()
    assert np.percentile(eb, 95) < block_p95 and np.median(eb) < 1.5, (eb.max(), np.median(eb))
    assert np.percentile(eth, 95) < angle_p95 and np.median(eth) < 2.0, (eth.max(), np.median(eth))
    # the pose is gym-pusht's body pose: origin and angle reproduce the centroid
    np.testing.assert_allclose(
        np.array([block_centroid(p) for p in d.block_pose]), d.block, atol=1e-6
    )
    # pixel coordinates are the world ones mapped back
    np.testing.assert_allclose(pixel_to_world(d.agent_px, (size, size)), d.agent, atol=1e-9)


def test_full_angle_range_is_recovered_not_only_the_axis():
    """The T has no rotational symmetry: turning it by 180 degrees must change the answer."""
    u = _env(96)
    for a in np.linspace(-np.pi + 0.05, np.pi - 0.05, 13):
        _place(u, (80.0, 80.0), (256.0, 230.0, a))
        d = detect(u.get_obs()["pixels"])
        assert _wrap_deg(d.block_angle - u.block.angle) < 5.5, (a, d.block_angle)


def test_lost_objects_give_nan_and_a_false_flag():
    u = _env(96)
    _place(u, (-80.0, 256.0), (256.0, 256.0, 0.3))  # the agent is out of the frame
    d = detect(u.get_obs()["pixels"])
    assert not d.agent_visible and np.isnan(d.agent).all() and np.isnan(d.agent_px).all()
    assert d.block_visible and np.isfinite(d.block_pose).all()
    blank = np.full((64, 64, 3), 255, np.uint8)
    d = detect(blank)
    assert not d.agent_visible and not d.block_visible
    assert np.isnan(d.block_angle) and np.isnan(d.block_pose).all()


def test_batches_of_any_shape_match_single_frames():
    frames, *_ = _random_states(64, 6)
    batch = detect(frames.reshape(2, 3, 64, 64, 3))
    assert batch.agent.shape == (2, 3, 2) and batch.block_angle.shape == (2, 3)
    for i in range(6):
        one = detect(frames[i])
        assert one.agent.shape == (2,) and one.block_angle.shape == ()
        np.testing.assert_allclose(batch.block_pose.reshape(6, 3)[i], one.block_pose)
        np.testing.assert_allclose(batch.agent.reshape(6, 2)[i], one.agent)


def test_bad_frames_are_refused_and_coordinates_round_trip():
    with pytest.raises(ValueError, match="uint8"):
        detect(np.zeros((64, 64, 3), np.float32))
    with pytest.raises(ValueError, match=r"\(\.\.\., H, W, 3\)"):
        detect(np.zeros((64, 64), np.uint8))
    q = np.array([[0.0, 0.0], [511.0, 17.5], [256.0, 300.0]])
    for size in ((64, 64), (96, 96), (48, 80)):
        np.testing.assert_allclose(pixel_to_world(world_to_pixel(q, size), size), q)
    # the centre of the first pixel of a 64-px frame sits 3.5 world units in
    np.testing.assert_allclose(pixel_to_world(np.zeros(2), (64, 64)), [3.5, 3.5])
