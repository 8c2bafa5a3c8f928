"""The learned simulator on the conference model SAMPO (``model.family=sampo``): WorldModelEnv
steps equal the model's own rollout with the same noise (with and without optical-flow
rectification), the vector form equals single environments, greedy sampling needs no noise, a
model without task heads gives reward 0 and no success, and MPC scoring runs through its
rollout."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import sampo.world.sampo.rollout as sampo_rollout
from sampo.control import WorldModelEnv, WorldModelScorer, WorldModelVectorEnv
from sampo.control.sampo_stepper import SampoStepper
from sampo.data.actions import ActionNormalizer
from sampo.data.store import EpisodeStore
from tests.helpers.task_world import write_task_store
from tests.world.test_sampo_baseline import tiny_sampo
from tests.world.testkit import PoolTokenizer

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    return EpisodeStore.open(write_task_store(tmp_path_factory.mktemp("sampo_env") / "data"))


def _actions(store, k: int, seed: int = 0) -> np.ndarray:
    lo, hi = np.asarray(store.meta.action_low), np.asarray(store.meta.action_high)
    return np.random.default_rng(seed).uniform(lo, hi, size=(k, len(lo))).astype(np.float32)


@pytest.mark.parametrize("rectification", [False, True])
def test_env_steps_equal_the_sampo_rollout_with_the_same_noise(store, monkeypatch, rectification):
    model, tok = tiny_sampo(seed=1, rectification=rectification), PoolTokenizer()
    env = WorldModelEnv(model, tok, store, max_episode_steps=10, success_threshold=1.0)
    assert isinstance(env.world.stepper, SampoStepper)
    opts = {"episode": 2, "start": 3}
    env.reset(seed=4, options=opts)
    stream = env.np_random.bit_generator.state
    raw = _actions(store, 4)
    got = [env.step(a) for a in raw]
    # replay the env's uniforms in the rollout (SAMPO's Gumbel noise, one uniform per code)
    rng = np.random.default_rng()
    rng.bit_generator.state = stream
    draws = iter([env.world.stepper.draw_noise(rng) for _ in raw])
    monkeypatch.setattr(
        sampo_rollout, "_uniforms",
        lambda *a: [torch.from_numpy(u)[None] for u in next(draws)],
    )  # fmt: skip
    norm = ActionNormalizer.from_meta(store.meta)
    ep = store.episode(2)
    res = model.rollout(
        np.array(ep.frames[3:5])[None], torch.from_numpy(norm.center(raw))[None],
        context_actions=torch.from_numpy(norm.center(np.array(ep.actions[3:4])))[None],
        tokenizer=tok,
    )  # fmt: skip
    for k, (obs, reward, term, trunc, info) in enumerate(got):
        np.testing.assert_allclose(info["latent"], res.latents[-1][0, k].numpy(), atol=1e-5)
        want = (res.frames[0, k].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        assert np.abs(obs.astype(int) - want.astype(int)).max() <= 1
        # no task heads: reward 0, never terminated, no success probability
        assert reward == 0.0 and not term and not trunc and "success_prob" not in info
    moved = [np.abs(np.diff([g[4]["latent"] for g in got], axis=0)).max()]
    assert max(moved) > 1e-3  # the imagined frames change over the episode


def test_vector_env_equals_single_envs_and_greedy_needs_no_noise(store):
    model, tok = tiny_sampo(seed=2), PoolTokenizer()
    raw = _actions(store, 3, seed=1)
    vec = WorldModelVectorEnv(model, tok, store, 2, max_episode_steps=10, success_threshold=1.0)
    vec.reset(seed=[5, 9])
    batched = [vec.step(np.stack([a, -a]))[0] for a in raw]
    for i, (seed, sign) in enumerate(((5, 1.0), (9, -1.0))):
        env = WorldModelEnv(model, tok, store, max_episode_steps=10, success_threshold=1.0)
        env.reset(seed=seed)
        for k, a in enumerate(raw):
            assert np.abs(env.step(sign * a)[0].astype(int) - batched[k][i].astype(int)).max() <= 1
    greedy = tiny_sampo(seed=2, sample_temperature=0.0)
    env = WorldModelEnv(greedy, tok, store, success_threshold=1.0)
    assert env.world.stepper.noise_shapes() == []
    frames = []
    for seed in (0, 1):  # same context, different random streams: the same greedy frames
        env.reset(seed=seed, options={"episode": 1, "start": 0})
        frames.append(env.step(raw[0])[0])
    assert np.array_equal(frames[0], frames[1])


def test_mpc_scorer_and_clear_errors_for_what_sampo_lacks(store):
    model, tok = tiny_sampo(seed=3), PoolTokenizer()
    norm = ActionNormalizer.from_meta(store.meta)
    with pytest.raises(ValueError, match="reward head"):
        WorldModelScorer(model, tok, norm, objective="reward")
    with pytest.raises(ValueError, match="proprioception head"):
        WorldModelEnv(model, tok, store, obs_type="pixels_agent_pos")
    ep = store.episode(0)
    scorer = WorldModelScorer(model, tok, norm, objective="goal", goal=np.array(ep.frames[5]))
    scorer.set_context(np.array(ep.frames[0:2]), np.array(ep.actions[0:1]))
    cands = _actions(store, 6 * 3).reshape(6, 3, -1)
    scores = scorer(cands)
    assert scores.shape == (6,) and np.isfinite(scores).all() and np.ptp(scores) > 0
    np.testing.assert_array_equal(scorer(cands), scores)  # common noise: a decision repeats
