"""Chunked closed-loop execution (eq. 25-27): L = 1 equals a stepwise loop, a chunk of L equals
stepping its actions, decoding only the chunk's last frame changes nothing, and the score is
eq. 27. The same loop runs a plain Gymnasium environment."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from sampo.control.closed_loop import discounted_return, run_closed_loop
from sampo.control.policies import CallablePolicy
from sampo.control.world_env import WorldModelEnv
from tests.helpers.task_world import tiny_world


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    model, tok, store = tiny_world(tmp_path_factory.mktemp("world"))
    return WorldModelEnv(model, tok, store, success_threshold=1.0, max_episode_steps=50)


def steering(chunk: int):
    """An image-dependent policy: pushes toward the brighter half of the frame, so a different
    imagined frame gives a different action chunk."""

    def fn(obs):
        f = obs.astype(np.float32).mean(-1)
        dx = np.tanh((f[:, 32:].mean() - f[:, :32].mean()) / 4.0) * 2.0
        dy = np.tanh((f[32:].mean() - f[:32].mean()) / 4.0) * 2.0
        return np.stack([np.linspace(dx, -dx, chunk), np.linspace(dy, 0.5 * dy, chunk)], 1)

    return CallablePolicy(fn)


def test_chunk_of_one_equals_a_stepwise_loop(env):
    traj = run_closed_loop(env, steering(1), chunk=1, chunks=6, seed=4, record="all")
    obs, _ = env.reset(seed=4)
    pol = steering(1)
    frames, rewards, actions = [obs], [], []
    for _ in range(6):
        a = pol.act(obs)[0]
        obs, r, term, trunc, _ = env.step(a)
        frames.append(obs)
        rewards.append(r)
        actions.append(a)
    assert np.array_equal(traj.actions, np.stack(actions))
    np.testing.assert_allclose(traj.rewards, rewards)
    assert all(np.array_equal(a, b) for a, b in zip(traj.frames, frames))
    assert traj.chunks == 6 and len(traj.observations) == 6
    assert len({a.tobytes() for a in traj.actions}) > 1  # the policy did react to the frames


def test_a_chunk_is_its_actions_stepped_and_decoding_the_last_frame_is_enough(env):
    chunk = 3
    fast = run_closed_loop(env, steering(chunk), chunk=chunk, chunks=3, seed=2)  # step_chunk
    full = run_closed_loop(env, steering(chunk), chunk=chunk, chunks=3, seed=2, record="all")
    assert np.array_equal(fast.actions, full.actions)
    np.testing.assert_allclose(fast.rewards, full.rewards)
    assert all(np.array_equal(a, b) for a, b in zip(fast.observations, full.observations))
    # stepping the same actions one by one, querying the policy only at chunk boundaries
    obs, _ = env.reset(seed=2)
    pol = steering(chunk)
    for n in range(3):
        assert np.array_equal(obs, fast.observations[n])
        for a in pol.act(obs):
            obs, *_ = env.step(a)
    assert len(fast.frames) == 0 and len(full.frames) == 10


def test_score_is_eq_27_and_episodes_stop_at_their_end(env):
    traj = run_closed_loop(env, steering(2), chunk=2, chunks=4, seed=0)
    gamma = 0.9
    assert traj.score("return", gamma) == pytest.approx(
        sum(gamma**k * r for k, r in enumerate(traj.rewards))
    )
    assert discounted_return([1.0, 1.0, 1.0], 0.5) == pytest.approx(1.75)
    assert traj.score("final_reward") == traj.rewards[-1]
    p = traj.score("max_success_prob")
    assert 0 < p < 1 and p == pytest.approx(float(np.max(traj.success)))
    assert traj.score("success", threshold=p) == 1.0
    assert traj.score("success", threshold=p + 1e-3) == 0.0
    w = env.world
    short = WorldModelEnv(w.model, w.tokenizer, w.store, max_episode_steps=5,
                          success_threshold=1.0)  # fmt: skip
    t = run_closed_loop(short, steering(2), chunk=2, chunks=10, seed=0)
    assert t.truncated and len(t.rewards) == 5 and t.chunks == 3


def test_the_same_loop_runs_any_gymnasium_env():
    real = gym.make("Pendulum-v1")
    t = run_closed_loop(real, CallablePolicy(lambda o: np.array([[o[1]], [-o[1]]])), 2, 5, seed=0)
    assert t.actions.shape == (10, 1) and np.isnan(t.success).all() and t.rewards.shape == (10,)
    with pytest.raises(ValueError, match="the chunk needs 3"):
        run_closed_loop(real, CallablePolicy(lambda o: np.zeros((2, 1))), 3, 1)
    with pytest.raises(ValueError, match="1-dimensional"):
        run_closed_loop(real, CallablePolicy(lambda o: np.zeros(2)), 1, 1)
