"""Policy adapters: a plain callable, a Gymnasium-style ``predict`` policy and a LeRobot-style
``select_action`` / ``reset`` policy run unchanged in the closed loop of the world model."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sampo.control.closed_loop import run_closed_loop
from sampo.control.policies import CallablePolicy, GymPolicy, LeRobotPolicy, Policy, as_chunk
from sampo.control.world_env import WorldModelEnv
from tests.helpers.task_world import tiny_world


class QueueLeRobot:
    """What a LeRobot ACT / diffusion policy does: predict ``n_action_steps`` actions from the
    observation when the queue is empty, hand them out one per ``select_action``."""

    def __init__(self, n_action_steps: int) -> None:
        self.n, self.queue, self.seen, self.resets = n_action_steps, [], [], 0

    def reset(self) -> None:
        self.queue.clear()
        self.resets += 1

    def select_action(self, batch):
        if not self.queue:
            img, state = batch["observation.image"], batch["observation.state"]
            assert img.dtype == torch.float32 and img.shape == (1, 3, 64, 64)
            assert float(img.min()) >= 0 and float(img.max()) <= 1 and state.shape == (1, 2)
            self.seen.append((img.clone(), state.clone()))
            base = torch.stack([img.mean() * 4 - 2, state[0, 0] * 0 + 0.25 * len(self.seen)])
            self.queue = [base * (k + 1) / self.n for k in range(self.n)]
        return self.queue.pop(0)[None]


class PredictPolicy:
    def __init__(self) -> None:
        self.calls = []

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls.append((state, bool(episode_start[0]), deterministic))
        return np.array([0.5, -0.5], np.float32), (0 if state is None else state + 1)


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    model, tok, store = tiny_world(tmp_path_factory.mktemp("world"))
    return WorldModelEnv(model, tok, store, obs_type="pixels_agent_pos", success_threshold=1.0)


def test_lerobot_policy_sees_lerobot_keys_and_replans_at_chunk_boundaries(env):
    lr = QueueLeRobot(n_action_steps=3)
    pol = LeRobotPolicy(lr, chunk=3)
    assert isinstance(pol, Policy)
    traj = run_closed_loop(env, pol, chunk=3, chunks=3, seed=0)
    assert lr.resets == 1 and len(lr.seen) == 3  # one prediction per chunk
    for (img, state), obs in zip(lr.seen, traj.observations):
        want = torch.from_numpy(obs["pixels"]).permute(2, 0, 1).float()[None] / 255
        assert torch.equal(img, want)
        np.testing.assert_allclose(state[0].numpy(), obs["agent_pos"])
    assert traj.actions.shape == (9, 2)
    np.testing.assert_allclose(traj.actions[2], 3 * traj.actions[0], rtol=1e-5)


def test_lerobot_transform_maps_actions_to_the_env_units(env):
    pol = LeRobotPolicy(QueueLeRobot(1), transform=lambda a, obs: a + 1.0)
    obs, _ = env.reset(seed=0)
    raw = LeRobotPolicy(QueueLeRobot(1)).act(obs)
    np.testing.assert_allclose(pol.act(obs), raw + 1.0)


def test_gym_policy_keeps_its_recurrent_state(env):
    p = PredictPolicy()
    traj = run_closed_loop(env, GymPolicy(p), chunk=1, chunks=3, seed=1)
    assert [c[:2] for c in p.calls] == [(None, True), (0, False), (1, False)]
    assert np.allclose(traj.actions, [0.5, -0.5])
    run_closed_loop(env, GymPolicy(p), chunk=1, chunks=1, seed=1)
    assert p.calls[-1][:2] == (None, True)  # reset() starts a new episode


def test_callable_and_chunk_shapes():
    pol = CallablePolicy(lambda o: [1.0, 2.0], action_dim=2)
    assert pol.act(None).shape == (2,)  # one action: the closed loop holds it for the chunk
    assert CallablePolicy(lambda o: [[1.0, 2.0]], action_dim=2).act(None).shape == (1, 2)
    assert as_chunk(np.zeros((4, 2))).shape == (4, 2)
    with pytest.raises(ValueError, match="chunk"):
        as_chunk(np.zeros((1, 2, 3)))
    with pytest.raises(ValueError, match="2-dimensional"):
        CallablePolicy(lambda o: [1.0], action_dim=2).act(None)
    with pytest.raises(TypeError, match="select_action"):
        LeRobotPolicy(object())
    with pytest.raises(TypeError, match="predict"):
        GymPolicy(object())
