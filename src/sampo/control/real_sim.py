"""Policies in the real ``gym-pusht`` simulator: chunked episodes and their scores.

An episode starts from a fixed seed (episode ``i`` of a run with seed ``s`` is seeded from
``SeedSequence([s, i])``, so every policy sees the same initial states, as in the data
collection) or from a given scene. The policy maps the observation to a chunk of L actions, the
chunk runs open loop, then the policy observes again (eq. 25-26), until ``steps`` actions ran or
the block covers the goal (gym-pusht's success: coverage > 0.95, which ends the episode). Per step
the coverage and gym-pusht's reward (coverage / 0.95, clipped to 1) are kept; the score of an
episode is its final coverage, success, and return (sum of rewards).

The environment, state cloning, the scene and the coverage come from
:mod:`sampo.control.pusht_sim` (whose names this module re-exports): :func:`clone_state` /
:func:`restore_state` copy the whole pymunk space so that a planner can branch from the current
state (:mod:`sampo.control.oracle_mpc`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from sampo.control.pusht_sim import (
    SUCCESS_THRESHOLD,
    SimState,
    clone_state,
    coverage,
    hold_still,
    make_env,
    physics_step,
    restore_state,
    reward,
    set_scene,
)
from sampo.core import stop_request
from sampo.data.pusht_detect import WORLD

__all__ = ["SUCCESS_THRESHOLD", "EpisodeResult", "RealSimConfig", "SimState", "clone_state"]
__all__ += ["coverage", "episode_seeds", "evaluate_policies", "make_env", "physics_step"]
__all__ += ["restore_state", "reward", "run_episode", "set_scene", "summarize"]


@dataclass
class RealSimConfig:
    episodes: int = 10
    steps: int = 200  # actions per episode at most (gym-pusht runs at 10 Hz)
    seed: int = 0
    image_size: int = 96
    agent_pos: bool = False  # give the policy the agent position (proprioception) too
    record_frames: bool = True

    def validate(self) -> None:
        if self.episodes < 1 or self.steps < 1:
            raise ValueError(f"episodes and steps must be >= 1, got {self.episodes}, {self.steps}")


@dataclass
class EpisodeResult:
    seed: int
    initial_coverage: float
    coverage: np.ndarray  # (T,) after each step
    rewards: np.ndarray  # (T,)
    actions: np.ndarray  # (T, 2) absolute targets sent to the simulator
    success: bool
    seconds: float
    frames: np.ndarray | None = None  # (T + 1, H, W, 3) uint8
    agent: np.ndarray | None = None  # (T + 1, 2) the simulator's agent position
    block_pose: np.ndarray | None = None  # (T + 1, 3) the simulator's block pose (x, y, angle)
    context: np.ndarray | None = None  # (warmup + 1, H, W, 3) frames up to the policy's first

    @property
    def final_coverage(self) -> float:
        return float(self.coverage[-1]) if len(self.coverage) else self.initial_coverage

    @property
    def ret(self) -> float:
        return float(self.rewards.sum())


def episode_seeds(seed: int, index: int) -> tuple[int, int]:
    """(env seed, policy seed) of episode ``index`` of a run with ``seed``."""
    a, b = np.random.SeedSequence([seed, index]).generate_state(2)
    return int(a), int(b)


def _check_chunk(chunk: Any, name: str) -> np.ndarray:
    a = np.asarray(chunk, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] != 2 or len(a) == 0:
        raise ValueError(f"policy {name}: action chunk must be (L, 2), got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"policy {name}: action chunk has non-finite values")
    return a


def run_episode(
    policy,
    env,
    steps: int,
    env_seed: int,
    policy_seed: int,
    agent_pos: bool = False,
    record_frames: bool = True,
    scene: tuple[np.ndarray, np.ndarray] | None = None,
    warmup: int = 0,
) -> EpisodeResult:
    """One chunked closed-loop episode of ``policy`` in ``env`` (see the module docstring).

    ``scene = (agent, block_pose)`` starts from that scene instead of the seed's random one. A
    policy with ``needs_sim = True`` (the oracle planner) also gets ``obs["sim_state"]``.
    ``warmup``: hold steps (the target is the agent's own position, the no-op command) executed
    before the policy starts, e.g. to give a world model its context frames; their frames are
    ``context`` (``warmup + 1`` frames, the last one the policy's first observation), and they
    count neither as steps nor in the scores. At rest they change nothing (but a block that
    gym-pusht's reset left overlapping a wall is pushed out over the first steps)."""
    t0 = time.time()
    u = env.unwrapped
    obs, _ = u.reset(seed=env_seed)
    if scene is not None:
        set_scene(u, *scene)
        obs = u.get_obs()
    context, obs = hold_still(u, obs, warmup)
    if callable(getattr(policy, "reset", None)):
        policy.reset(policy_seed)
    name = getattr(policy, "name", type(policy).__name__)
    frames = [obs["pixels"]] if record_frames else None
    cov, rew, acts, success = [], [], [], False
    agent, pose = [np.array(u.agent.position)], [_pose(u)]
    c0 = coverage(u)
    while len(acts) < steps and not success:
        o = {"pixels": obs["pixels"], "agent_pos": obs["agent_pos"] if agent_pos else None}
        if getattr(policy, "needs_sim", False):
            o["sim_state"] = clone_state(u)
        for a in _check_chunk(policy(o), name):
            a = np.clip(a, 0.0, WORLD)
            obs, r, term, _, info = u.step(a)
            stop_request.raise_if_requested()  # a signal pymunk's render callback swallowed
            cov.append(info["coverage"])
            rew.append(r)
            acts.append(a)
            agent.append(np.array(u.agent.position))
            pose.append(_pose(u))
            if record_frames:
                frames.append(obs["pixels"])
            if term or len(acts) >= steps:
                success = bool(term)
                break
    return EpisodeResult(
        seed=env_seed,
        initial_coverage=c0,
        coverage=np.asarray(cov, dtype=np.float64),
        rewards=np.asarray(rew, dtype=np.float64),
        actions=np.asarray(acts, dtype=np.float32).reshape(-1, 2),
        success=success,
        seconds=time.time() - t0,
        frames=np.stack(frames) if record_frames else None,
        agent=np.asarray(agent),
        block_pose=np.asarray(pose),
        context=np.stack(context),
    )


def _pose(u) -> np.ndarray:
    return np.array([*u.block.position, u.block.angle])


def summarize(results: list[EpisodeResult]) -> dict[str, Any]:
    """Mean / std final coverage, success rate, mean return and time over episodes."""
    fc = np.array([r.final_coverage for r in results])
    return {
        "episodes": len(results),
        "final_coverage": float(fc.mean()),
        "final_coverage_std": float(fc.std()),
        "success": float(np.mean([r.success for r in results])),
        "return": float(np.mean([r.ret for r in results])),
        "steps": float(np.mean([len(r.rewards) for r in results])),
        "seconds_per_episode": float(np.mean([r.seconds for r in results])),
        "per_episode_final_coverage": [round(float(x), 4) for x in fc],
    }


def evaluate_policies(
    policies: dict[str, Any], cfg: RealSimConfig | None = None, progress: bool = False
) -> tuple[dict[str, dict[str, Any]], dict[str, list[EpisodeResult]]]:
    """Run every policy for ``cfg.episodes`` episodes from the same seeds; (summaries, episodes)."""
    from tqdm import tqdm

    cfg = cfg or RealSimConfig()
    cfg.validate()
    env = make_env(cfg.image_size)
    episodes: dict[str, list[EpisodeResult]] = {}
    bar = tqdm(total=len(policies) * cfg.episodes, desc="real sim", disable=not progress)
    for name, policy in policies.items():
        episodes[name] = []
        for i in range(cfg.episodes):
            env_seed, pol_seed = episode_seeds(cfg.seed, i)
            episodes[name].append(
                run_episode(
                    policy, env, cfg.steps, env_seed, pol_seed, cfg.agent_pos, cfg.record_frames
                )
            )
            bar.update(1)
    bar.close()
    env.close()
    return {n: summarize(r) for n, r in episodes.items()}, episodes
