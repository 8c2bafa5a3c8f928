"""The library API as a careless user calls it (report of 2026-12-25, items A1-A23): wrappers
around a world-model environment are honoured by the closed loop, adapters take what policies
really return, the planner and the environments refuse bad arguments before they act, and a
loaded model keeps what it was trained with (tokenizer, state statistics)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import torch
from gymnasium.wrappers import TimeLimit, TransformReward

from sampo.control.closed_loop import run_closed_loop
from sampo.control.latent_score import WorldModelScorer
from sampo.control.mpc import PlannerConfig, optimize
from sampo.control.policies import CallablePolicy, GymPolicy, LeRobotPolicy
from sampo.control.vector_env import WorldModelVectorEnv
from sampo.control.vp2 import VP2Predictor
from sampo.control.world_env import WorldModelEnv
from sampo.control.world_spec import load_world
from sampo.core.config import ConfigError
from sampo.data.actions import ActionNormalizer
from sampo.world import WorldModel
from sampo.world.rollout import rollout
from tests.helpers.task_world import tiny_world
from tests.helpers.tiny_world import tiny_tokenizer


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return tiny_world(tmp_path_factory.mktemp("world"))


def push(_obs):
    return np.tile(np.array([1.0, -1.0], np.float32), (8, 1))


def test_the_closed_loop_steps_through_every_wrapper(world):
    """A1: the chunk goes through the wrappers' step (TimeLimit ends the episode, TransformReward
    scales the reward); a bare environment takes the batched step_chunk path with the same
    numbers as stepping."""
    model, tok, store = world
    env = lambda: WorldModelEnv(model, tok, store, max_episode_steps=100,  # noqa: E731
                                terminate_on_success=False)  # untrained success head  # fmt: skip
    limited = run_closed_loop(TimeLimit(env(), 4), CallablePolicy(push), chunk=8, chunks=2, seed=0)
    assert len(limited.rewards) == 4 and limited.truncated
    bare = run_closed_loop(env(), CallablePolicy(push), chunk=8, chunks=2, seed=0)
    stepped = run_closed_loop(env(), CallablePolicy(push), chunk=8, chunks=2, seed=0, record="all")
    np.testing.assert_allclose(bare.rewards, stepped.rewards, rtol=1e-5)
    scaled = run_closed_loop(TransformReward(env(), lambda r: 100 * r), CallablePolicy(push),
                             chunk=8, chunks=2, seed=0)  # fmt: skip
    np.testing.assert_allclose(scaled.rewards, 100 * bare.rewards, rtol=1e-5)


def test_plain_functions_and_single_actions_fill_the_chunk(world):
    """A9, A10: a plain function is a policy; one action (A,) is held for the whole chunk."""
    model, tok, store = world
    env = WorldModelEnv(model, tok, store, terminate_on_success=False)
    traj = run_closed_loop(env, lambda o: np.array([1.0, 0.5]), chunk=4, chunks=2, seed=0)
    assert traj.actions.shape == (8, 2) and np.all(traj.actions == [1.0, 0.5])
    with pytest.raises(TypeError, match="needs act"):
        run_closed_loop(WorldModelEnv(model, tok, store), object(), chunk=2, chunks=1)
    with pytest.raises(ValueError, match="returned 2 actions, the chunk needs 4"):
        run_closed_loop(WorldModelEnv(model, tok, store), lambda o: np.zeros((2, 2)),
                        chunk=4, chunks=1)  # fmt: skip


def test_adapters_take_what_policies_return():
    """A3, A11, A22: a bf16 LeRobot action converts; a predict() that returns no (action, state)
    tuple and a select_action() of the wrong shape are named."""

    class Bf16:
        def reset(self):
            pass

        def select_action(self, batch):
            return torch.full((1, 2), 0.5, dtype=torch.bfloat16)

    obs = np.zeros((8, 8, 3), np.uint8)
    assert np.all(LeRobotPolicy(Bf16(), chunk=3).act(obs) == 0.5)

    class Chunky(Bf16):
        def select_action(self, batch):
            return torch.zeros(1, 4, 2)

    with pytest.raises(ValueError, match=r"select_action: expected one action.*\(1, 4, 2\)"):
        LeRobotPolicy(Chunky()).act(obs)

    class NoTuple:
        def predict(self, obs, state=None, episode_start=None, deterministic=True):
            return np.zeros(2)

    with pytest.raises(TypeError, match=r"must return \(action, state\).*shape \(2,\)"):
        GymPolicy(NoTuple()).act(obs)


def test_the_planner_refuses_what_it_cannot_plan_with():
    """A4, A12, A13, A23, A24."""
    cfg = PlannerConfig(samples=16, horizon=3, iterations=2, elites=4)
    score = lambda x: -np.abs(x).sum((1, 2))  # noqa: E731
    with pytest.raises(ValueError, match="bounds: must be finite"):
        optimize(score, np.array([-np.inf, -1.0]), np.array([np.inf, 1.0]), cfg)
    PlannerConfig(planner="mppi", samples=10).validate()  # elites are CEM's alone
    with pytest.raises(ConfigError, match="elites"):
        PlannerConfig(planner="cem", samples=10).validate()
    with pytest.raises(ConfigError, match="min_std"):
        PlannerConfig(min_std=0.9, init_std=0.5).validate()
    lo, hi = np.array([-1.0, -1.0]), np.array([1.0, 1.0])
    for planner in ("cem", "mppi"):
        nan = PlannerConfig(planner=planner, samples=16, horizon=3, elites=4)
        with pytest.raises(ValueError, match="every candidate scored NaN"):
            optimize(lambda x: np.full(len(x), np.nan), lo, hi, nan)
    a = optimize(score, lo, hi, cfg, rng=7).actions  # a seed is taken as a generator's
    b = optimize(score, lo, hi, cfg, rng=np.random.default_rng(7)).actions
    assert np.array_equal(a, b)


def test_ode_step_lists_of_the_wrong_length_are_refused_at_once(world):
    """A5: rollout, the MPC scorer and the VP² adapter check the steps before sampling."""
    model, tok, store = world
    frames = torch.from_numpy(np.array(store.episode(0).frames[:2]))[None]
    for bad in ([1, 1], [1, 1, 1, 1, 1], [1, 0, 1, 1]):
        with pytest.raises(ConfigError, match="steps"):
            rollout(model, frames, torch.zeros(1, 2, 2), context_actions=torch.zeros(1, 1, 2),
                    tokenizer=tok, steps=bad)  # fmt: skip
    norm = ActionNormalizer.from_meta(store.meta)
    with pytest.raises(ConfigError, match="needs 4 entries"):
        WorldModelScorer(model, tok, norm, steps=[1, 1])
    with pytest.raises(ConfigError, match="needs 4 entries"):
        VP2Predictor(model, tok, norm, steps=[1, 1])
    out = rollout(model, frames, torch.zeros(1, 2, 2), context_actions=torch.zeros(1, 1, 2),
                  tokenizer=tok, steps=(1, 1, 1, 1))  # a tuple is a list of counts  # fmt: skip
    assert out.frames.shape[1] == 2


def test_a_chunk_is_checked_before_its_first_step(world):
    """A6, A19: a NaN in the chunk's second action leaves the environment where it was."""
    model, tok, store = world
    env = WorldModelEnv(model, tok, store)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions\[1\]: holds NaN"):
        env.step_chunk(np.array([[1.0, 0.0], [np.nan, 0.0]]))
    assert env.step(np.zeros(2))[4]["step"] == 1  # nothing was executed
    with pytest.raises(ValueError, match="L >= 1"):
        env.step_chunk(np.zeros((0, 2)))
    with pytest.raises(ValueError, match="decode: must be last|all"):
        env.step_chunk(np.zeros((2, 2)), decode="bogus")


@pytest.mark.parametrize(
    "options, match",
    [({"episod": 1}, r"unknown key\(s\) \['episod'\]"),
     ({"start": 2}, r"needs options\['episode'\]"),
     ({"episode": 1.7}, "must be a whole number"),
     ({"episode": "one"}, "must be a whole number"),
     ({"frames": np.zeros((2, 64, 64, 3), np.uint8), "actions": np.zeros((1, 2)), "episode": 2},
      "pass one kind")],
)  # fmt: skip
def test_reset_options_are_read_strictly(world, options, match):
    """A8: a misspelt or contradictory option is an error, not a silently random start."""
    model, tok, store = world
    with pytest.raises(ValueError, match=match):
        WorldModelEnv(model, tok, store).reset(seed=0, options=options)
    assert WorldModelEnv(model, tok, store).reset(options={"episode": 2.0})[1]["episode"] == 2


def test_a_loaded_model_keeps_its_tokenizer_and_state_statistics(world, tmp_path):
    """A2, A7, A14, A15: the model's own state statistics win over a store's; a loaded model
    refuses a tokenizer it was not trained with; the loaders take a run directory and name a
    file or a tokenizer for what it is."""
    model, tok, store = world
    model.save_pretrained(tmp_path / "run" / "model", tokenizer=tok)
    loaded = WorldModel.from_pretrained(tmp_path / "run")  # the run directory, as load_world
    assert loaded.tokenizer_fingerprint == tok.fingerprint()
    with pytest.raises(ValueError, match="trained with tokenizer"):
        WorldModelEnv(loaded, tiny_tokenizer(seed=5), store)
    with pytest.raises(NotADirectoryError, match="a file"):
        WorldModel.from_pretrained(tmp_path / "run" / "model" / "world_model.json")
    with pytest.raises(FileNotFoundError, match="a tokenizer"):
        load_world(tmp_path / "run" / "model" / "tokenizer")
    loaded.proprio_stats = (np.array([10.0, 20.0], np.float32), np.array([2.0, 4.0], np.float32))
    env = WorldModelEnv(loaded, tok, store, obs_type="pixels_agent_pos")
    assert np.array_equal(env.world.state_mean, [10.0, 20.0])  # not the store's train split
    with pytest.warns(UserWarning, match="normalised units"):
        WorldModelEnv(model, tok, store.meta, obs_type="pixels_agent_pos")


def test_construction_checks_solver_dtype_and_vector_arguments(world):
    """A17, A23."""
    model, tok, store = world
    with pytest.raises(ConfigError, match="env.solver"):
        WorldModelEnv(model, tok, store, solver="rk4")
    with pytest.raises(ConfigError, match="env.dtype"):
        WorldModelEnv(model, tok, store, dtype="fp16")
    with pytest.raises(ValueError, match="num_envs: must be a whole number"):
        WorldModelVectorEnv(model, tok, store, 2.5)
    venv = WorldModelVectorEnv(model, tok, store, 2)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        _, info = venv.reset(seed=np.int64(3))
    single = WorldModelEnv(model, tok, store).reset(seed=4)[1]
    assert info["start"][1] == single["start"] and info["episode"][1] == single["episode"]


def test_scorer_and_vp2_name_a_wrong_action_size(world):
    """A20: the action size, the context actions and an empty batch are named up front."""
    model, tok, store = world
    norm = ActionNormalizer.from_meta(store.meta)
    frames = np.array(store.episode(0).frames[:2])
    scorer = WorldModelScorer(model, tok, norm)
    with pytest.raises(ValueError, match=r"context actions: 2 frames need the 1 raw actions"):
        scorer.set_context(frames, np.zeros((3, 2)))
    scorer.set_context(frames, np.zeros((1, 2)))
    for bad in (np.zeros((4, 3, 3)), np.zeros((0, 3, 2)), np.zeros((4, 0, 2))):
        with pytest.raises(ValueError, match=r"expected \(N >= 1, H >= 1, A=2\)"):
            scorer(bad)
    vp2 = VP2Predictor(model, tok, norm)
    video = np.zeros((1, 2, 64, 64, 3), np.float32)
    with pytest.raises(ValueError, match=r"A=2\), got \(1, 4, 3\)"):
        vp2({"video": video, "actions": np.zeros((1, 4, 3))})
    with pytest.raises(ValueError, match="divide uint8 frames by 255"):
        vp2({"video": (video + 1) * 255, "actions": np.zeros((1, 4, 2))})
