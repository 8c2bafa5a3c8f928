"""Chunked closed-loop execution, paper eq. 25-27.

The policy maps the latest observation to a chunk of L actions (eq. 25); the environment executes
the chunk step by step (eq. 26; inside the world model that is L incremental steps of its
key/value cache); the last observation of the chunk goes back to the policy; K chunks make the
horizon H = K L. The trajectory is scored by eq. 27,
``J(pi) = sum_{k=1}^{H} gamma^{k-1} R(z_{t+k})``, with the reward head's rewards (or the real
simulator's), or by a success / progress estimate. Any Gymnasium environment works, so the same
loop runs a policy in the real simulator and in :class:`~sampo.control.world_env.WorldModelEnv`
(where, when nothing asks for the intermediate frames, only the last frame of each chunk is
decoded).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import gymnasium as gym
import numpy as np

from sampo.control.policies import CallablePolicy, Policy, as_chunk

SCORES = ("return", "success", "final_reward", "max_success_prob")


def discounted_return(rewards, gamma: float = 1.0) -> float:
    """Eq. 27 for one trajectory: ``sum_k gamma^{k-1} r_k``."""
    r = np.asarray(rewards, dtype=np.float64)
    return float(np.sum(r * gamma ** np.arange(r.shape[-1]), axis=-1)) if r.size else 0.0


@dataclass
class Trajectory:
    actions: np.ndarray  # (H, A) executed, as the policy gave them
    rewards: np.ndarray  # (H,)
    success: np.ndarray  # (H,): success probability (imagined) or 0/1 (real); NaN if unknown
    observations: list[Any] = field(default_factory=list)  # the policy's inputs, one per chunk
    frames: list[np.ndarray] = field(default_factory=list)  # every frame, with record="all"
    infos: list[dict] = field(default_factory=list)  # the last step's info of every chunk
    terminated: bool = False
    truncated: bool = False
    chunks: int = 0

    def score(self, kind: str = "return", gamma: float = 1.0, threshold: float = 0.5) -> float:
        """``return``: eq. 27 with discount ``gamma``; ``success``: 1 if the success signal
        reached ``threshold`` at some step; ``max_success_prob``: its maximum; ``final_reward``:
        the last reward (a progress estimate, e.g. PushT's coverage reward)."""
        if kind == "return":
            return discounted_return(self.rewards, gamma)
        if kind == "final_reward":
            return float(self.rewards[-1]) if self.rewards.size else 0.0
        s = self.success[np.isfinite(self.success)]
        if kind == "success":
            return float(bool(s.size and s.max() >= threshold))
        if kind == "max_success_prob":
            return float(s.max()) if s.size else float("nan")
        raise ValueError(f"score: kind must be one of {'|'.join(SCORES)}, got {kind!r}")


def _success_of(info: dict) -> float:
    for key in ("success_prob", "is_success", "success"):
        if key in info and info[key] is not None:
            return float(info[key])
    return float("nan")


def _frame_of(obs) -> np.ndarray:
    return np.asarray(obs["pixels"] if isinstance(obs, dict) else obs).copy()


# the wrappers gym.make adds that change nothing a step returns: step_chunk may go past them
PASSIVE_WRAPPERS = (gym.wrappers.OrderEnforcing, gym.wrappers.PassiveEnvChecker)


def _behind_passive_wrappers(env):
    """``env.unwrapped`` where only passive wrappers stand in front of it, else None: any other
    wrapper's step (a time limit, a reward transform) would be skipped by the bare environment's
    ``step_chunk``."""
    inner = env
    while inner is not inner.unwrapped:
        if not isinstance(inner, PASSIVE_WRAPPERS):
            return None
        inner = inner.env
    return inner


def run_closed_loop(env, policy: Policy, chunk: int, chunks: int, *, seed: int | None = None,
                    options: dict | None = None, record: str = "chunks") -> Trajectory:  # fmt: skip
    """Run ``policy`` for ``chunks`` chunks of ``chunk`` actions from ``env.reset(seed, options)``
    (stopping early when the episode ends). A policy returning a longer chunk has its first
    ``chunk`` actions executed; one action ``(A,)`` is held for the chunk. A plain function is
    taken as :class:`CallablePolicy`. The policy's chunk goes through ``env.step`` (every
    wrapper's), or through the environment's ``step_chunk`` in one call where ``env`` is a bare
    world-model environment (behind no wrapper but ``gym.make``'s order and passive checkers).
    ``record``: ``"chunks"`` keeps the policy's inputs, ``"all"`` also
    every frame (a video of the episode), ``"none"`` neither."""
    if not callable(getattr(policy, "act", None)):
        if not callable(policy):
            raise TypeError(
                "policy: needs act(observation) and reset() (sampo.control.policies), or is a "
                f"function obs -> action; got {type(policy).__name__}"
            )
        policy = CallablePolicy(policy)
    if chunk < 1 or chunks < 1:
        raise ValueError(f"chunk and chunks must be >= 1, got {chunk} and {chunks}")
    if record not in ("chunks", "all", "none"):
        raise ValueError(f"record: must be chunks|all|none, got {record!r}")
    dim = int(np.prod(env.action_space.shape))
    obs, _ = env.reset(seed=seed, options=options)
    policy.reset()
    observe = getattr(policy, "observe", None)
    bare = _behind_passive_wrappers(env)
    fast = getattr(bare, "step_chunk", None) if bare is not None else None
    use_fast = callable(fast) and not callable(observe) and record != "all"
    acts, rewards, success, infos, seen, frames = [], [], [], [], [], []
    if record == "all":
        frames.append(_frame_of(obs))
    term = trunc = False
    n = 0
    while n < chunks:
        n += 1
        if record != "none":
            seen.append(obs)
        raw = policy.act(obs)
        plan = as_chunk(raw, dim, "policy.act")
        if np.ndim(raw) == 1:  # one action: held for the chunk
            plan = np.repeat(plan, chunk, axis=0)
        if plan.shape[0] < chunk:
            raise ValueError(
                f"policy.act: returned {plan.shape[0]} actions, the chunk needs {chunk}"
            )
        plan = plan[:chunk]
        if use_fast:
            obs, r, term, trunc, step_infos = fast(plan, decode="last")
            acts.extend(plan[: len(r)])
            rewards.extend(float(x) for x in r)
            success.extend(_success_of(i) for i in step_infos)
            info = step_infos[-1]
        else:
            for a in plan:
                obs, r, term, trunc, info = env.step(a)
                acts.append(a)
                rewards.append(float(r))
                success.append(_success_of(info))
                if record == "all":
                    frames.append(_frame_of(obs))
                if callable(observe):
                    observe(a, obs)
                if term or trunc:
                    break
        infos.append(info)
        if term or trunc:
            break
    return Trajectory(
        np.asarray(acts, np.float32).reshape(-1, dim), np.asarray(rewards, np.float64),
        np.asarray(success, np.float64), seen, frames, infos, bool(term), bool(trunc), n,
    )  # fmt: skip
