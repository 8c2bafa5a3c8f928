"""The imagined environment under Gymnasium's registry: ``gym.make`` / ``gym.make_vec`` give the
same environments as the constructors, a checkpoint without a store names what is missing, and
the closed loop keeps its batched chunk path behind ``gym.make``'s passive wrappers only."""

from __future__ import annotations

import shutil

import gymnasium as gym
import numpy as np
import pytest

import sampo
from sampo.control import ENV_ID, WorldModelEnv, WorldModelVectorEnv, run_closed_loop
from tests.helpers.task_world import tiny_world


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    root = tmp_path_factory.mktemp("registered")
    model, tok, store = tiny_world(root / "data")
    model.save_pretrained(root / "model", tokenizer=tok)
    return root / "model", store


def test_make_gives_the_shipped_env_of_the_constructor():
    env = gym.make(ENV_ID, obs_type="pixels_agent_pos")
    assert isinstance(env.unwrapped, WorldModelEnv)
    direct = sampo.pretrained("pusht").env(obs_type="pixels_agent_pos")
    a, _ = env.reset(seed=3)
    b, _ = direct.reset(seed=3)
    assert np.array_equal(a["pixels"], b["pixels"])
    act = np.array([8.0, -5.0], np.float32)
    a, ra, *_ = env.step(act)
    b, rb, *_ = direct.step(act)
    assert np.array_equal(a["pixels"], b["pixels"]) and ra == rb


def test_make_vec_builds_one_batched_env():
    venv = gym.make_vec(ENV_ID, num_envs=3)
    assert isinstance(venv, WorldModelVectorEnv) and venv.num_envs == 3
    obs, _ = venv.reset(seed=0)
    obs, rew, term, trunc, _ = venv.step(np.zeros((3, 2), np.float32))
    assert obs.shape == (3, 64, 64, 3) and rew.shape == (3,)


def test_a_saved_checkpoint_needs_its_store(saved):
    path, store = saved
    with pytest.raises(ValueError, match="data: .* names no store"):
        gym.make(ENV_ID, checkpoint=str(path))
    env = gym.make(
        ENV_ID, checkpoint=str(path), data=store, max_episode_steps=3, terminate_on_success=False
    )  # an untrained success head
    obs, _ = env.reset(seed=0)
    steps = 0
    while True:
        *_, term, trunc, _ = env.step(np.zeros(2, np.float32))
        steps += 1
        if term or trunc:
            break
    assert steps == 3  # gym.make's max_episode_steps: Gymnasium's TimeLimit
    with pytest.raises(FileNotFoundError, match="not found"):
        gym.make(ENV_ID, checkpoint=str(path / "missing"))


def test_a_training_run_finds_its_store_in_its_config(saved, tmp_path):
    """A ``sampo train`` run directory names its store (``data.dir`` of ``config.yaml``), as the
    commands read it."""
    path, store = saved
    run = tmp_path / "run"
    shutil.copytree(path, run / "model")
    (run / "config.yaml").write_text(f"data:\n  dir: {store.root}\n")
    env = gym.make(ENV_ID, checkpoint=str(run))
    assert env.unwrapped.world.store.root == store.root
    venv = gym.make_vec(ENV_ID, num_envs=2, checkpoint=str(run))
    assert venv.num_envs == 2


def test_the_closed_loop_keeps_its_chunk_path_behind_passive_wrappers(saved, monkeypatch):
    path, store = saved
    calls = []
    real = WorldModelEnv.step_chunk

    def counted(self, actions, decode="last"):
        calls.append(len(actions))
        return real(self, actions, decode)

    monkeypatch.setattr(WorldModelEnv, "step_chunk", counted)
    policy = lambda obs: np.tile(np.array([1.0, -1.0], np.float32), (4, 1))  # noqa: E731
    made = gym.make(ENV_ID, checkpoint=str(path), data=store, terminate_on_success=False)
    fast = run_closed_loop(made, policy, chunk=4, chunks=2, seed=0)
    assert calls == [4, 4]  # OrderEnforcing and PassiveEnvChecker do not block the batched path
    stepped = run_closed_loop(made, policy, chunk=4, chunks=2, seed=0, record="all")
    assert calls == [4, 4]  # record="all" steps one action at a time
    np.testing.assert_allclose(fast.rewards, stepped.rewards, rtol=1e-5)
    limited = gym.make(ENV_ID, checkpoint=str(path), data=store, terminate_on_success=False,
                       max_episode_steps=6)  # fmt: skip
    cut = run_closed_loop(limited, policy, chunk=4, chunks=2, seed=0)
    assert calls == [4, 4] and len(cut.rewards) == 6 and cut.truncated  # TimeLimit honoured
