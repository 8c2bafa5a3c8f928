"""WorldModelEnv: Gymnasium's checker, incremental steps equal to Algorithm 2's rollout, resets
from the store and from caller frames, the action conventions, and clear errors."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

from sampo.control.world_env import WorldModelEnv
from sampo.data.actions import ActionNormalizer
from sampo.data.state import StateNormalizer
from sampo.world.rollout import rollout
from tests.helpers.task_world import task_model, tiny_world
from tests.helpers.tiny_world import tiny_model, tiny_tokenizer


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return tiny_world(tmp_path_factory.mktemp("world"))


def make_env(world, **kw):
    model, tok, store = world
    kw.setdefault("render_mode", "rgb_array")
    return WorldModelEnv(model, tok, store, **kw)


@pytest.mark.parametrize("obs_type", ["pixels", "pixels_agent_pos"])
def test_passes_gymnasium_env_checker(world, obs_type):
    env = make_env(world, obs_type=obs_type, success_threshold=1.0)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # advice only: raw-unit action bounds, unbounded state
        check_env(env, skip_render_check=False)
    obs, _ = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert np.array_equal(env.render(), obs["pixels"] if isinstance(obs, dict) else obs)


def test_steps_equal_a_rollout_of_the_same_actions(world):
    """Each step is one incremental key/value-cache step of Algorithm 2: with the same context,
    actions and noise, the env's frames, rewards, success and proprio equal rollout()'s."""
    model, tok, store = world
    ident = {"state_mean": [0.0, 0.0], "state_std": [1.0, 1.0]}  # compare with the raw head
    env = make_env(world, success_threshold=1.0, max_episode_steps=10, **ident)
    obs, info = env.reset(seed=0, options={"episode": 2, "start": 3})
    ep = store.episode(2)
    assert np.array_equal(obs, ep.frames[4]) and info["episode"] == 2
    rng = np.random.default_rng(7)
    raw = rng.uniform(-2, 2, size=(4, 2)).astype(np.float32)
    got = [env.step(a) for a in raw]
    # the same noise: replay the env's stream
    env_rng = np.random.default_rng()
    env_rng.bit_generator.state = _stream_after_reset(
        env, seed=0, options={"episode": 2, "start": 3}
    )
    noise = [env.world.stepper.draw_noise(env_rng) for _ in raw]
    norm = ActionNormalizer.from_meta(store.meta)
    ctx = np.array(ep.frames[3:5])[None]
    ctx_a = torch.from_numpy(norm.center(np.array(ep.actions[3:4])))[None]
    res = _rollout_with_noise(
        model, tok, ctx, ctx_a, torch.from_numpy(norm.center(raw))[None], noise
    )
    for k, (o, r, term, trunc, inf) in enumerate(got):
        want = (res.frames[0, k].permute(1, 2, 0).numpy() * 255).round().astype(np.uint8)
        assert np.abs(o.astype(int) - want.astype(int)).max() <= 1
        assert r == pytest.approx(float(res.rewards[0, k]), abs=1e-5)
        assert inf["success_prob"] == pytest.approx(float(res.success[0, k]), abs=1e-5)
        np.testing.assert_allclose(inf["proprio"], res.proprio[0, k].numpy(), atol=1e-5)
        np.testing.assert_allclose(inf["latent"], res.latents[-1][0, k].numpy(), atol=1e-5)
        assert not term and not trunc


def _stream_after_reset(env, seed, options):
    env.reset(seed=seed, options=options)
    return env.np_random.bit_generator.state


def _rollout_with_noise(model, tok, ctx, ctx_a, plan, noise):
    """The reference rollout() (``fast=False``: the env's fast path must match it to float32
    rounding) with the per-step noise of the env, by feeding a generator-free sampler."""
    steps = iter(noise)
    orig = model.sample_next

    def sample_next(states, history, action, noise=None, generator=None, **kw):
        drawn = next(steps)
        return orig(states, history, action, noise=[torch.from_numpy(x)[None] for x in drawn], **kw)

    model.sample_next = sample_next
    try:
        return rollout(model, ctx, plan, context_actions=ctx_a, tokenizer=tok, fast=False)
    finally:
        del model.sample_next


def test_seeded_episodes_repeat_and_seeds_differ(world):
    env = make_env(world)
    a = np.array([1.0, -0.5], np.float32)
    runs = []
    for seed in (5, 5, 6):
        obs, info = env.reset(seed=seed)
        runs.append((info["episode"], info["start"], obs, env.step(a)[0]))
    assert runs[0][:2] == runs[1][:2] and np.array_equal(runs[0][3], runs[1][3])
    assert runs[0][:2] != runs[2][:2] or not np.array_equal(runs[0][3], runs[2][3])


def test_reset_from_caller_frames_equals_reset_from_the_store(world):
    _, _, store = world
    env = make_env(world)
    ep = store.episode(3)
    a = np.array([0.5, 0.5], np.float32)
    env.reset(seed=1, options={"episode": 3, "start": 2})
    from_store = env.step(a)
    opts = {"frames": np.array(ep.frames[2:4]), "actions": np.array(ep.actions[2:3])}
    obs, info = env.reset(seed=1, options=opts)
    assert info["episode"] == -1 and np.array_equal(obs, ep.frames[3])
    from_caller = env.step(a)
    assert np.array_equal(from_store[0], from_caller[0]) and from_store[1] == from_caller[1]


def test_reward_success_truncation_and_termination(world):
    env = make_env(world, max_episode_steps=3, success_threshold=1.0)
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(3)]
    assert flags == [(False, False), (False, False), (False, True)]
    env = make_env(world, success_threshold=0.0)  # any probability reaches 0
    env.reset(seed=0)
    _, _, term, trunc, info = env.step(np.zeros(2, np.float32))
    assert term and not trunc and 0 < info["success_prob"] < 1


def test_agent_pos_from_the_head_in_stored_units(world):
    """The proprioception head learns the state normalised by the train split's statistics; the
    env maps its output back with them (or with the statistics it is given)."""
    _, _, store = world
    given = make_env(
        world, obs_type="pixels_agent_pos", state_mean=[10.0, 20.0], state_std=[2.0, 4.0]
    )
    obs, _ = given.reset(seed=0, options={"episode": 2, "start": 0})
    np.testing.assert_allclose(obs["agent_pos"], store.episode(2).state[1])  # the stored state
    obs, _, _, _, info = given.step(np.zeros(2, np.float32))
    np.testing.assert_allclose(obs["agent_pos"], info["proprio"])
    default = make_env(world, obs_type="pixels_agent_pos")
    norm = StateNormalizer.from_store(store, "train")
    np.testing.assert_allclose(default.world.state_mean, norm.mean)
    assert norm.std.min() > 1.0  # the square moves: a real spread, not the identity
    default.reset(seed=0, options={"episode": 2, "start": 0})
    q = norm.normalize(default.step(np.zeros(2, np.float32))[4]["proprio"])  # the head's output
    np.testing.assert_allclose(info["proprio"], q * [2.0, 4.0] + [10.0, 20.0], rtol=1e-4)


def test_out_of_bounds_actions_are_clipped(world):
    env = make_env(world)
    env.reset(seed=2)
    big = env.step(np.array([9.0, -9.0], np.float32))
    env.reset(seed=2)
    edge = env.step(np.array([2.0, -2.0], np.float32))
    assert big[4]["action_clipped"] and not edge[4]["action_clipped"]
    assert np.array_equal(big[0], edge[0]) and big[1] == edge[1]


@pytest.mark.parametrize(
    "action, match",
    [(np.zeros(3), r"expected shape \(2,\)"), (np.zeros((1, 2)), "expected shape"),
     (np.array([np.nan, 0.0]), "NaN or inf"), (np.array([np.inf, 0.0]), "NaN or inf")],
)  # fmt: skip
def test_bad_actions_are_refused(world, action, match):
    env = make_env(world)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        env.step(action)


def test_bad_reset_options(world):
    env = make_env(world)
    with pytest.raises(ValueError, match="no episode 99"):
        env.reset(options={"episode": 99})
    with pytest.raises(ValueError, match=r"options\['start'\]"):
        env.reset(options={"episode": 0, "start": 11})
    with pytest.raises(ValueError, match=r"options\['frames'\]"):
        env.reset(
            options={"frames": np.zeros((2, 32, 32, 3), np.uint8), "actions": np.zeros((1, 2))}
        )
    with pytest.raises(ValueError, match=r"options\['actions'\]"):
        env.reset(options={"frames": np.zeros((2, 64, 64, 3), np.uint8)})
    with pytest.raises(RuntimeError, match="reset"):
        make_env(world).step(np.zeros(2))


def test_an_action_free_model_or_mismatched_data_is_refused(world):
    _, tok, store = world
    with pytest.raises(ValueError, match="action-free"):
        WorldModelEnv(tiny_model("action_conditioned=false"), tok, store)
    with pytest.raises(ValueError, match="action_dim"):
        WorldModelEnv(tiny_model("action_dim=3"), tok, store)
    with pytest.raises(ValueError, match="proprioception head"):
        WorldModelEnv(tiny_model(), tok, store, obs_type="pixels_agent_pos")


def test_from_pretrained_and_bad_checkpoints(world, tmp_path):
    model, tok, store = world
    model.save_pretrained(tmp_path / "run" / "model", tokenizer=tok)
    env = WorldModelEnv.from_pretrained(tmp_path / "run", store.root)  # a run directory
    obs, _ = env.reset(seed=0)
    assert obs.shape == (64, 64, 3)
    with pytest.raises(FileNotFoundError, match="not found"):
        WorldModelEnv.from_pretrained(tmp_path / "nowhere", store.root)
    bad = tmp_path / "run" / "model" / "world_model.json"
    meta = json.loads(bad.read_text())
    meta["config"].pop("planner_dim")
    bad.write_text(json.dumps(meta))
    with pytest.raises(
        ValueError, match=r"world_model.json: field 'config' lacks keys \['planner_dim'\]"
    ):
        WorldModelEnv.from_pretrained(tmp_path / "run" / "model", store.root)
    bad.write_text("{not json")
    with pytest.raises(ValueError, match="world_model.json: corrupt"):
        WorldModelEnv.from_pretrained(tmp_path / "run", store.root)


def test_a_model_whose_tokenizer_does_not_fit_is_refused(world):
    _, _, store = world
    model = task_model("scales=[1,2,4]", "ode_steps=[2,2,2]")
    with pytest.raises(ValueError, match="scales"):
        WorldModelEnv(model, tiny_tokenizer(), store)
