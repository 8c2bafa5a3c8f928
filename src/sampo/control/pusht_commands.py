"""PushT's two action conventions, and policies that cross between them.

The simulator (and every camera-only policy of :mod:`sampo.control.pusht_policies`) takes
ABSOLUTE PD targets in the 512 x 512 world; the episode store, and so the world model, takes
RELATIVE commands ``a_t = target_t - agent_t`` (the displacement from the agent's position at
step t, bounded per axis by the store's ``action_low`` / ``action_high``; :mod:`sampo.data.pusht`).

- :func:`targets_to_commands`: target -> command, given the agent position. Inside the world model
  the position is the model's own estimate of the current frame (the proprioception head, or the
  detector on the decoded frame; :mod:`sampo.evaluation.policy_ranking`), in the real simulator
  it is the simulator's.
- :class:`CommandsAsTargets`: runs a closed-loop policy on relative commands (``act`` /
  ``observe`` / ``reset``, e.g. :class:`~sampo.control.mpc.MPCController`) in the real simulator
  through :func:`sampo.control.real_sim.run_episode`: it is called every step, executes the
  policy's chunk one action at a time, each turned into the target ``agent + a`` with the
  agent position measured at that step (as the data collection did), and reports every step's
  frame and executed command back through ``observe``. ``decisions`` / ``seconds`` count the
  policy's ``act`` calls of the current episode and the time they took.
- :class:`RandomCommands`: i.i.d. uniform commands within the bounds (the random baseline).
"""

from __future__ import annotations

import time

import numpy as np

from sampo.data.pusht_detect import WORLD


def targets_to_commands(targets, agent, low, high) -> np.ndarray:
    """Absolute targets ``(..., 2)`` -> relative commands ``clip(target - agent, low, high)``."""
    t, p = np.asarray(targets, np.float64), np.asarray(agent, np.float64)
    return np.clip(t - p, low, high).astype(np.float32)


class CommandsAsTargets:
    """A relative-command policy as a real-simulator policy (module doc). ``obs`` must carry
    ``agent_pos`` (run it with ``run_episode(..., agent_pos=True)``)."""

    def __init__(self, policy, low, high, name: str | None = None) -> None:
        self.policy = policy
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.name = name or getattr(policy, "name", type(policy).__name__)
        self.reset()

    def reset(self, seed: int | None = None) -> None:
        if seed is not None and hasattr(self.policy, "seed"):
            self.policy.seed = int(seed)
        self.policy.reset()
        self._queue: list[np.ndarray] = []
        self._prev: np.ndarray | None = None
        self.decisions, self.seconds = 0, 0.0

    def __call__(self, obs) -> np.ndarray:
        agent = obs.get("agent_pos") if isinstance(obs, dict) else None
        if agent is None:
            raise ValueError(
                f"policy {self.name}: needs obs['agent_pos'] (run with agent_pos=True)"
            )
        agent = np.asarray(agent, np.float64)
        observe = getattr(self.policy, "observe", None)
        if self._prev is not None and callable(observe):
            observe(self._prev, obs)
        if not self._queue:
            t0 = time.perf_counter()
            chunk = np.asarray(self.policy.act(obs), np.float32).reshape(-1, self.low.shape[0])
            self.seconds += time.perf_counter() - t0
            self.decisions += 1
            self._queue = list(chunk)
        cmd = np.clip(self._queue.pop(0), self.low, self.high)
        target = np.clip(agent + cmd, 0.0, WORLD)
        self._prev = (target - agent).astype(np.float32)  # the command the simulator gets
        return target[None].astype(np.float32)


class RandomCommands:
    """i.i.d. uniform relative commands within ``[low, high]``, one per call."""

    name = "random"

    def __init__(self, low, high, seed: int = 0) -> None:
        self.low, self.high = np.asarray(low, np.float32), np.asarray(high, np.float32)
        self.seed = seed
        self.reset()

    def reset(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def act(self, obs) -> np.ndarray:
        return self.rng.uniform(self.low, self.high)[None].astype(np.float32)
