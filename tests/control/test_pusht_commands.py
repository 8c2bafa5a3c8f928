"""PushT's two action conventions: a relative-command policy runs in the real simulator with
every command turned into the target agent + a at the agent's measured position; the shaped
planning score read from frames by the detector matches the score of the true state."""

from __future__ import annotations

import numpy as np
import pytest

from sampo.control.pusht_commands import CommandsAsTargets, RandomCommands, targets_to_commands
from sampo.control.pusht_score import FrameScore, pose_distance, shaped_score
from sampo.control.real_sim import coverage, episode_seeds, make_env, reward, run_episode, set_scene
from sampo.data.pusht_detect import GOAL_POSE


class Scripted:
    """Relative commands (L, 2) from a fixed list, recording what observe() reports."""

    def __init__(self, chunk=3):
        self.chunk, self.seed = chunk, 0
        self.seen = []

    def reset(self):
        self.k = 0
        self.seen = []

    def act(self, obs):
        out = np.array([[30.0 * np.cos(0.7 * (self.k + i)), 150.0] for i in range(self.chunk)])
        self.k += self.chunk
        return out

    def observe(self, action, obs):
        self.seen.append((np.array(action), np.array(obs["pixels"])))


def test_commands_become_targets_at_the_measured_agent_position():
    low, high = np.array([-100.0, -100.0]), np.array([100.0, 100.0])
    inner = Scripted(chunk=3)
    pol = CommandsAsTargets(inner, low, high)
    env = make_env(64)
    es, ps = episode_seeds(0, 0)
    r = run_episode(pol, env, 7, es, ps, agent_pos=True)
    cmds = r.actions - r.agent[:-1]  # what the simulator got, relative to the agent then
    want = np.array([[30.0 * np.cos(0.7 * k), 100.0] for k in range(7)])  # 150 clipped to 100
    np.testing.assert_allclose(cmds, want, atol=1e-3)
    assert pol.decisions == 3  # chunks of 3: steps 0, 3, 6
    # observe() got every executed command with the frame it led to (all but the last step's)
    assert len(inner.seen) == 6
    np.testing.assert_allclose(np.stack([a for a, _ in inner.seen]), cmds[:6], atol=1e-3)
    np.testing.assert_array_equal(inner.seen[2][1], r.frames[3])
    with pytest.raises(ValueError, match="agent_pos"):
        run_episode(pol, env, 2, es, ps, agent_pos=False)
    np.testing.assert_allclose(targets_to_commands([[500.0, 10.0]], [[100.0, 50.0]], low, high),
                               [[100.0, -40.0]])  # fmt: skip
    rnd = RandomCommands(low, high, seed=1)
    a = np.concatenate([rnd.act(None) for _ in range(200)])
    assert a.shape == (200, 2) and (a >= low).all() and (a <= high).all() and a.std() > 40


def test_frame_score_reads_the_shaped_score_of_the_true_state():
    env = make_env(64)
    scenes = [
        (np.array([120.0, 400.0]), np.array([300.0, 230.0, np.pi / 4 + 0.6])),
        (np.array([400.0, 120.0]), np.array([180.0, 330.0, -1.0])),
        (np.array([256.0, 440.0]), GOAL_POSE),
    ]
    frames, truth = [], []
    for agent, pose in scenes:
        set_scene(env, agent, pose)
        frames.append(env.get_obs()["pixels"])
        truth.append(shaped_score(reward(coverage(env)), pose, agent))
    got = FrameScore()(np.stack(frames), None)  # no rewards: the pose / reach part only
    want = np.array([shaped_score(0.0, p, a) for a, p in scenes])
    np.testing.assert_allclose(got, want, atol=0.08)  # detector error at 64 px: ~1-5 units
    assert truth[2] == 1.0 and pose_distance(GOAL_POSE) == pytest.approx(0.0)
    with_r = FrameScore()(np.stack(frames), np.array([0.2, 0.0, 1.0]))
    assert with_r[2] == 1.0 and with_r[0] == pytest.approx(got[0] + 0.2)
    assert got[0] > got[1]  # the nearer T scores higher
    # a lost T counts as far away
    blank = np.full((1, 64, 64, 3), 255, np.uint8)
    assert FrameScore()(blank, np.zeros(1))[0] < got.min() - 1.0
