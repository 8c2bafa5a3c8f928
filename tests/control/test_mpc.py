"""CEM and MPPI find the optimum of known score functions, score every candidate of an iteration
in one batched call, and drive a receding-horizon controller; the world-model scorer scores all
candidates in one latent rollout without decoding and equals a direct rollout's return."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch

from sampo.control.closed_loop import run_closed_loop
from sampo.control.latent_score import WorldModelScorer
from sampo.control.mpc import CPU_DEFAULTS, VP2_DEFAULTS, MPCController, PlannerConfig, optimize
from sampo.control.policies import CallablePolicy
from sampo.core.config import ConfigError
from sampo.data.actions import ActionNormalizer
from sampo.world.rollout import rollout
from tests.helpers.task_world import tiny_world

LOW, HIGH = np.array([-2.0, 0.0]), np.array([2.0, 10.0])


def quadratic(target):
    calls = []

    def score(a):
        calls.append(a.shape)
        return -((a - target) ** 2).sum(axis=(1, 2))

    return score, calls


@pytest.mark.parametrize(
    "cfg, tol",
    [(PlannerConfig("cem", samples=64, horizon=5, iterations=12, elites=8), 0.05),
     (PlannerConfig("mppi", samples=128, horizon=5, iterations=15, temperature=0.5,
                    noise_std=0.3), 0.15)],
)  # fmt: skip
def test_planners_find_the_optimum_of_a_known_score(cfg, tol):
    rng = np.random.default_rng(0)
    target = rng.uniform(LOW + 0.2 * (HIGH - LOW), HIGH - 0.2 * (HIGH - LOW), size=(5, 2))
    score, calls = quadratic(target)
    res = optimize(score, LOW, HIGH, cfg, np.random.default_rng(1))
    err = np.abs(res.actions - target) / (HIGH - LOW)  # in units of the action range
    assert err.max() < tol
    assert calls == [(cfg.samples, 5, 2)] * cfg.iterations  # one batched call per iteration
    assert res.history[-1] > res.history[0] and res.evaluations == cfg.samples * cfg.iterations
    # an optimum outside the bounds: the plan sits on the bound
    outside = target.copy()
    outside[:, 0] = 5.0
    res = optimize(quadratic(outside)[0], LOW, HIGH, cfg, np.random.default_rng(1))
    assert np.all(res.actions[:, 0] <= 2.0) and np.all(res.actions[:, 0] > 2.0 - 8 * tol)


def test_planner_config_and_score_errors():
    assert (VP2_DEFAULTS.samples, VP2_DEFAULTS.horizon, VP2_DEFAULTS.replan_every) == (200, 10, 1)
    CPU_DEFAULTS.validate()
    with pytest.raises(ConfigError, match="planner.elites"):
        PlannerConfig(samples=4, elites=8).validate()
    with pytest.raises(ConfigError, match="planner.planner"):
        PlannerConfig(planner="random").validate()
    with pytest.raises(ValueError, match="returned 1 scores for 200"):
        optimize(lambda a: np.zeros(1), LOW, HIGH)
    with pytest.raises(ValueError, match="init"):
        optimize(lambda a: np.zeros(len(a)), LOW, HIGH, init=np.zeros((3, 2)))


class DotEnv(gym.Env):
    """A dot on a 32x32 image moved by the action (pixels per step); reward -|p - goal|."""

    def __init__(self):
        self.action_space = gym.spaces.Box(-3, 3, (2,), np.float32)
        self.observation_space = gym.spaces.Box(0, 255, (32, 32, 3), np.uint8)
        self.goal = np.array([24.0, 8.0])

    def _obs(self):
        img = np.zeros((32, 32, 3), np.uint8)
        x, y = np.clip(np.round(self.p), 0, 31).astype(int)
        img[y, x] = 255
        return img

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.p = self.np_random.uniform(4, 12, size=2)
        return self._obs(), {}

    def step(self, a):
        self.p = np.clip(self.p + np.clip(a, -3, 3), 0, 31)
        return self._obs(), -float(np.abs(self.p - self.goal).sum()), False, False, {}


class DotScorer:
    """Knows the dot's dynamics; reads the position from the newest context frame."""

    def __init__(self, goal):
        self.goal, self.contexts = goal, []

    def set_context(self, frames, actions):
        self.contexts.append((frames.shape[0], actions.shape))
        y, x = np.argwhere(frames[-1, ..., 0] == 255)[0]
        self.p = np.array([x, y], np.float64)

    def __call__(self, acts):
        p = self.p + np.cumsum(np.clip(acts, -3, 3), axis=1)
        return -np.abs(p - self.goal).sum(-1).sum(-1)


@pytest.mark.parametrize("planner", ["cem", "mppi"])
def test_receding_horizon_controller_beats_random(planner):
    env = DotEnv()
    cfg = PlannerConfig(planner, samples=64, horizon=6, iterations=3, elites=8, replan_every=2,
                        temperature=1.0)  # fmt: skip
    scorer = DotScorer(env.goal)
    mpc = MPCController(scorer, [-3, -3], [3, 3], cfg, context=2, seed=0)
    t = run_closed_loop(env, mpc, chunk=2, chunks=8, seed=0)
    rnd = run_closed_loop(
        env, CallablePolicy(lambda o: env.np_random.uniform(-3, 3, 2)), 1, 16, seed=0
    )
    assert t.rewards[-1] > -2.0 > rnd.rewards[-1]  # reached the goal (within rounding)
    assert mpc.decisions == 8
    assert scorer.contexts[0] == (1, (0, 2)) and scorer.contexts[1] == (2, (1, 2))


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    return tiny_world(tmp_path_factory.mktemp("world"))


def test_world_model_scorer_is_one_undecoded_rollout_equal_to_a_direct_one(world, monkeypatch):
    model, tok, store = world
    norm = ActionNormalizer.from_meta(store.meta)
    ep = store.episode(2)
    frames, acts = np.array(ep.frames[0:2]), np.array(ep.actions[0:1])
    scorer = WorldModelScorer(model, tok, norm, gamma=0.8, seed=3)
    scorer.set_context(frames, acts)
    cands = np.random.default_rng(0).uniform(-2, 2, size=(7, 4, 2)).astype(np.float32)
    seen = []
    orig = model.rollout  # the scorer rolls out through the model's own rollout
    monkeypatch.setattr(model, "rollout", lambda *a, **k: seen.append(a[1].shape) or orig(*a, **k))
    monkeypatch.setattr(tok, "decode", lambda *a: pytest.fail("a planning rollout decoded a frame"))
    got = scorer(cands)
    assert seen == [(7, 4, 2)]
    monkeypatch.undo()
    res = rollout(model, frames[None], torch.from_numpy(norm.center(cands)),
                  context_actions=torch.from_numpy(norm.center(acts))[None], tokenizer=tok,
                  seed=3, shared_noise=True)  # fmt: skip
    want = (res.rewards * 0.8 ** torch.arange(4.0)).sum(1).numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    assert len(set(got.tolist())) == 7  # the candidates' actions matter
    # goal objective: minus the distance of the last latent to the goal's
    goal = WorldModelScorer(model, tok, norm, objective="goal", goal=np.array(ep.frames[5]), seed=3)
    goal.set_context(frames, acts)
    zg = tok.encode(np.array(ep.frames[5:6]))[0].detach()
    np.testing.assert_allclose(
        goal(cands), -((res.latents[-1][:, -1] - zg) ** 2).mean((1, 2, 3)).numpy(), rtol=1e-5
    )


def test_world_model_scorer_errors(world):
    model, tok, store = world
    norm = ActionNormalizer.from_meta(store.meta)
    with pytest.raises(ValueError, match="objective"):
        WorldModelScorer(model, tok, norm, objective="speed")
    s = WorldModelScorer(model, tok, norm)
    with pytest.raises(RuntimeError, match="set_context"):
        s(np.zeros((2, 3, 2)))
    with pytest.raises(ValueError, match="uint8 frames"):
        s.set_context(np.zeros((2, 64, 64, 3)))


def test_the_current_mean_is_scored_and_the_best_candidate_is_kept():
    target = np.array([[1.0, 3.0], [-0.5, 8.0], [0.2, 5.0]])
    seen = []

    def score(a):
        seen.append(a.copy())
        return -((a - target) ** 2).sum(axis=(1, 2))

    cfg = PlannerConfig("cem", samples=16, horizon=3, iterations=3, elites=4, execute="best")
    res = optimize(score, LOW, HIGH, cfg, np.random.default_rng(0), init=target)
    np.testing.assert_allclose(seen[0][0], target, atol=1e-5)  # candidate 0 is the warm start
    assert res.score == pytest.approx(0.0, abs=1e-9)  # ... and nothing beats it
    np.testing.assert_allclose(res.best, target, atol=1e-5)
    every = np.concatenate([-((c - target) ** 2).sum(axis=(1, 2)) for c in seen])
    assert res.score == pytest.approx(every.max())  # the best over all iterations
    with pytest.raises(ConfigError, match="planner.execute"):
        PlannerConfig(execute="median").validate()


def test_frames_objective_decodes_only_the_last_frame_with_the_last_reward(world, monkeypatch):
    from sampo.tokenizer.autoencoder import to_uint8

    model, tok, store = world
    norm = ActionNormalizer.from_meta(store.meta)
    ep = store.episode(2)
    frames, acts = np.array(ep.frames[0:2]), np.array(ep.actions[0:1])
    calls = []

    def frame_score(f, r):
        calls.append((f.shape, f.dtype, np.array(r)))
        return f.reshape(len(f), -1).mean(1) / 255.0 + r

    scorer = WorldModelScorer(model, tok, norm, objective="frames", frame_score=frame_score,
                              seed=3)  # fmt: skip
    scorer.set_context(frames, acts)
    cands = np.random.default_rng(0).uniform(-2, 2, size=(5, 4, 2)).astype(np.float32)
    decoded = []
    orig = tok.decode
    monkeypatch.setattr(tok, "decode", lambda z: decoded.append(tuple(z.shape)) or orig(z))
    got = scorer(cands)
    monkeypatch.undo()
    assert len(decoded) == 1 and decoded[0][0] == 5  # one batch: the last frame of each
    assert calls[0][0] == (5, 64, 64, 3) and calls[0][1] == np.uint8
    res = rollout(model, frames[None], torch.from_numpy(norm.center(cands)),
                  context_actions=torch.from_numpy(norm.center(acts))[None], tokenizer=tok,
                  seed=3, shared_noise=True)  # fmt: skip
    last = to_uint8(res.frames[:, -1])
    want = last.reshape(5, -1).mean(1) / 255.0 + res.rewards[:, -1].numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-5)
    with pytest.raises(ValueError, match="frame_score"):
        WorldModelScorer(model, tok, norm, objective="frames")
