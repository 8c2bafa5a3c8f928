"""Oracle MPC on PushT: CEM with the true simulator as its model (issue 12's upper reference).

At each decision the planner clones the real simulator's state (:func:`real_sim.clone_state`),
scores every candidate sequence of ``horizon`` absolute PD targets by restoring the clone into its
own state-only gym-pusht and stepping it, and executes the first ``replan_every`` actions of the
best sequence open loop (receding horizon); the next decision warm-starts from the rest of the
plan. It is a policy like the camera ones (``reset(seed)``, ``obs -> (L, 2)``) that also reads
``obs["sim_state"]`` (``needs_sim``), which :func:`real_sim.run_episode` provides.

Objectives (``objective``):

- ``"coverage"``: the sum of gym-pusht's rewards over the horizon, what a reward head predicts;
- ``"shaped"`` (default): :func:`sampo.control.pusht_score.shaped_score` at the end of the
  horizon: the reward, minus ``w_pose`` x the final mean distance of the T's 8 corner keypoints
  to the goal's (per 100 world units), minus ``w_reach`` x the agent's distance to the block
  centroid beyond 60 units (per 100): with an 8-step horizon the coverage alone is flat (zero)
  wherever the block is far from the goal, which is most of the initial states, so the oracle
  needs the pose distance to be an upper reference. The world-model planner scores the same
  quantity from decoded frames (:class:`sampo.control.pusht_score.FrameScore`).

The candidates run through :func:`real_sim.physics_step` (gym-pusht's step without the coverage,
observation and info it computes every step; bit for bit the same physics), and the coverage is
computed where the objective reads it. Costs, measured on one core of this machine (shared,
load average ~4 on 2 cores): a restore 0.8 ms, an action's physics 0.24 ms, a coverage 0.5 ms;
a candidate of the defaults (H = 8, shaped) ~3.3 ms, a decision (48 samples x 3 iterations)
0.65 s; replanning every 4 steps, an episode took 11.4 s on average (69 steps to success; see
docs/control.md). VP²'s setting (200 samples, H = 10, replanning every step) is
``OracleConfig(planner=replace(ORACLE_DEFAULTS, samples=200, horizon=10, replan_every=1))``:
~20x the cost per executed step.

The optimiser is :func:`sampo.control.mpc.optimize` (CEM), the same one the world-model planner
uses; the oracle executes the best candidate found (with the true simulator the score is
deterministic up to the contact order, see :mod:`~sampo.control.real_sim`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from sampo.control.mpc import PlannerConfig, optimize
from sampo.control.pusht_score import keypoints, pose_distance, shaped_score
from sampo.control.real_sim import coverage, make_env, physics_step, restore_state, reward
from sampo.data.pusht_detect import WORLD

__all__ = ["ORACLE_DEFAULTS", "OracleConfig", "OracleMPC", "keypoints", "pose_distance"]

# CEM of 48 samples x 3 iterations refitted to the 6 best, H = 8, replanning every 4 steps; the
# first std is 0.4 of the normalised [-1, 1] range (0.2 of the workspace), the floor 0.02
ORACLE_DEFAULTS = PlannerConfig(
    "cem", samples=48, horizon=8, iterations=3, elites=6, init_std=0.4, min_std=0.02,
    momentum=0.0, replan_every=4, execute="best",
)  # fmt: skip


@dataclass
class OracleConfig:
    objective: str = "shaped"  # "shaped" or "coverage"
    w_pose: float = 1.0
    w_reach: float = 0.3
    planner: PlannerConfig = field(default_factory=lambda: replace(ORACLE_DEFAULTS))

    @property
    def horizon(self) -> int:
        return self.planner.horizon

    @property
    def replan_every(self) -> int:
        return self.planner.replan_every

    def validate(self) -> None:
        if self.objective not in ("shaped", "coverage"):
            raise ValueError(f"oracle MPC: objective must be shaped or coverage: {self.objective}")
        self.planner.validate()


class OracleMPC:
    """CEM over absolute PD targets, scored by the true simulator (state cloning)."""

    needs_sim = True
    name = "oracle_mpc"

    def __init__(self, cfg: OracleConfig | None = None):
        self.cfg = cfg or OracleConfig()
        self.cfg.validate()
        self.model = make_env(obs_type="state")
        self.reset(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.plan: np.ndarray | None = None
        self.decisions, self.seconds, self.evaluations = 0, 0.0, 0

    def _score(self, state, cand: np.ndarray) -> np.ndarray:
        m, cfg = self.model, self.cfg
        out = np.empty(len(cand))
        for i, seq in enumerate(cand):
            restore_state(m, state)
            if cfg.objective == "coverage":  # gym-pusht's return over the horizon
                total = 0.0
                for k, a in enumerate(seq):
                    physics_step(m, a)
                    r = reward(coverage(m))
                    total += r
                    if r >= 1.0:  # success ends the episode: the rest counts as reward 1
                        total += len(seq) - k - 1
                        break
                out[i] = total
                continue
            for a in seq:
                physics_step(m, a)
            pose = np.array([*m.block.position, m.block.angle])
            agent = np.array(m.agent.position)
            out[i] = shaped_score(reward(coverage(m)), pose, agent, cfg.w_pose, cfg.w_reach)
        return out

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        state = obs.get("sim_state") if isinstance(obs, dict) else None
        if state is None:
            raise ValueError("oracle MPC: the observation has no 'sim_state' (run it in real_sim)")
        t0 = time.time()
        cfg = self.cfg
        agent = np.array(state.agent)
        if self.plan is None:
            mean = np.repeat(agent[None], cfg.horizon, 0)
        else:  # warm start: the rest of the last plan, then hold its last target
            rest = self.plan[cfg.replan_every :]
            pad = np.repeat(self.plan[-1:], cfg.horizon - len(rest), 0)
            mean = np.concatenate([rest, pad])
        res = optimize(
            lambda c: self._score(state, c), np.zeros(2), np.full(2, WORLD), cfg.planner,
            self.rng, mean,
        )  # fmt: skip
        self.plan = res.best if cfg.planner.execute == "best" else res.actions
        self.decisions += 1
        self.evaluations += res.evaluations
        self.seconds += time.time() - t0
        return res.best[: cfg.replan_every].astype(np.float32)
