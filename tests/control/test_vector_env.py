"""WorldModelVectorEnv equals N single WorldModelEnvs (Gymnasium's SyncVectorEnv of them) given
the same seeds, in every autoreset mode, while running one batched pass per step."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium.vector import AutoresetMode, SyncVectorEnv

from sampo.control.stepper import LatentStepper
from sampo.control.vector_env import WorldModelVectorEnv
from sampo.control.world_env import WorldModelEnv
from tests.helpers.task_world import tiny_world

N = 3


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return tiny_world(tmp_path_factory.mktemp("world"), "sample_temperature=1.0")


def _threshold(world) -> float:
    """A success threshold that some steps reach and others do not (so episodes end at
    different times and autoresets desynchronise the environments)."""
    model, tok, store = world
    env = WorldModelEnv(model, tok, store, success_threshold=1.0)
    probs = []
    for seed in range(4):
        env.reset(seed=seed)
        for _ in range(4):
            probs.append(env.step(env.action_space.sample())[4]["success_prob"])
    return float(np.quantile(probs, 0.8))


def _pair(world, mode, **kw):
    model, tok, store = world
    kw = {"max_episode_steps": 4, "obs_type": "pixels_agent_pos", **kw}
    sync = SyncVectorEnv(
        [lambda: WorldModelEnv(model, tok, store, **kw) for _ in range(N)], autoreset_mode=mode
    )
    vec = WorldModelVectorEnv(model, tok, store, N, autoreset_mode=mode, **kw)
    return sync, vec


def _same_obs(a, b):
    assert np.abs(a["pixels"].astype(int) - b["pixels"].astype(int)).max() <= 1
    np.testing.assert_allclose(a["agent_pos"], b["agent_pos"], atol=1e-4)


@pytest.mark.parametrize("mode", [AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP])
def test_vector_env_equals_n_single_envs(world, mode, monkeypatch):
    sync, vec = _pair(world, mode, success_threshold=_threshold(world))
    calls = []
    orig = LatentStepper.step

    def counting(self, slots, actions, noise):
        calls.append(len(slots))
        return orig(self, slots, actions, noise)

    monkeypatch.setattr(LatentStepper, "step", counting)
    o1, i1 = sync.reset(seed=11)
    o2, i2 = vec.reset(seed=11)
    _same_obs(o1, o2)
    assert list(i1["episode"]) == list(i2["episode"]) and list(i1["start"]) == list(i2["start"])
    rng = np.random.default_rng(0)
    ended = 0
    for _ in range(12):
        a = rng.uniform(-3, 3, size=(N, 2)).astype(np.float32)  # some out of bounds: clipped
        r1 = sync.step(a)
        calls.clear()
        r2 = vec.step(a)
        assert len(calls) <= 1  # one batched pass for all running environments
        _same_obs(r1[0], r2[0])
        np.testing.assert_allclose(r1[1], r2[1], atol=1e-5)
        assert np.array_equal(r1[2], r2[2]) and np.array_equal(r1[3], r2[3])
        for key in ("step", "episode", "start"):
            if key in r1[4]:
                assert np.array_equal(r1[4][f"_{key}"], r2[4][f"_{key}"])
                assert np.array_equal(r1[4][key][r1[4][f"_{key}"]], r2[4][key][r2[4][f"_{key}"]])
        if "success_prob" in r1[4]:
            m = r1[4]["_success_prob"]
            np.testing.assert_allclose(
                r1[4]["success_prob"][m], r2[4]["success_prob"][m], atol=1e-5
            )
        if mode == AutoresetMode.SAME_STEP and "final_obs" in r1[4]:
            assert np.array_equal(r1[4]["_final_obs"], r2[4]["_final_obs"])
        ended += int(r1[2].sum() + r1[3].sum())
    assert ended >= 2  # the episodes did end (and autoreset) on the way
    assert vec.metadata["autoreset_mode"] == mode


def test_one_batched_pass_even_when_environments_desynchronise(world, monkeypatch):
    _, vec = _pair(world, AutoresetMode.NEXT_STEP, success_threshold=_threshold(world))
    sizes = []
    orig = LatentStepper.step
    monkeypatch.setattr(
        LatentStepper, "step", lambda self, s, a, n: sizes.append(len(s)) or orig(self, s, a, n)
    )
    vec.reset(seed=3)
    rng = np.random.default_rng(1)
    for _ in range(12):
        before = len(sizes)
        running = N - int(vec._ended.sum())
        vec.step(rng.uniform(-2, 2, size=(N, 2)).astype(np.float32))
        assert len(sizes) - before == (1 if running else 0)  # one pass, whatever the autoresets
        if running:
            assert sizes[-1] == running  # the resetting environments sit it out
    assert max(sizes) == N and 0 < min(sizes) < N  # the environments did desynchronise


def test_disabled_autoreset_and_reset_mask(world):
    _, vec = _pair(world, AutoresetMode.DISABLED, max_episode_steps=2, success_threshold=1.0)
    vec.reset(seed=0)
    vec.step(np.zeros((N, 2), np.float32))
    _, _, _, trunc, _ = vec.step(np.zeros((N, 2), np.float32))
    assert trunc.all()
    with pytest.raises(ValueError, match="reset_mask"):
        vec.step(np.zeros((N, 2), np.float32))
    vec.reset(options={"reset_mask": np.array([True, False, True])})
    with pytest.raises(ValueError, match=r"environments \[1\] ended"):
        vec.step(np.zeros((N, 2), np.float32))
    obs, info = vec.reset(options={"reset_mask": np.array([False, True, False])})
    assert list(info["_step"]) == [False, True, False]
    _, _, _, trunc, info = vec.step(np.zeros((N, 2), np.float32))
    assert not trunc.any() and list(info["step"]) == [1, 1, 1]


def test_per_environment_reset_options_and_bad_actions(world):
    _, _, store = world
    _, vec = _pair(world, AutoresetMode.NEXT_STEP)
    obs, info = vec.reset(seed=0, options={"episode": [2, 3, 2], "start": [0, 1, 2]})
    for i, (e, s) in enumerate([(2, 0), (3, 1), (2, 2)]):
        assert np.array_equal(obs["pixels"][i], store.episode(e).frames[s + 1])
    assert list(info["episode"]) == [2, 3, 2]
    with pytest.raises(ValueError, match=r"expected shape \(3, 2\)"):
        vec.step(np.zeros((2, 2), np.float32))
    bad = np.zeros((N, 2), np.float32)
    bad[1, 0] = np.nan
    with pytest.raises(ValueError, match=r"actions\[1\]: holds NaN"):
        vec.step(bad)
    with pytest.raises(ValueError, match=r"options\['episode'\]: needs 3 entries"):
        vec.reset(options={"episode": [2, 3]})
