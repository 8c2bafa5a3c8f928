"""Oracle MPC on PushT: CEM with the true simulator as its model (issue 12's upper reference).

At each decision the planner clones the real simulator's state (:func:`real_sim.clone_state`),
scores every candidate sequence of ``horizon`` absolute PD targets by restoring the clone into its
own state-only gym-pusht and stepping it, and executes the first ``replan_every`` actions of the
best sequence open loop (receding horizon); the next decision warm-starts from the rest of the
plan. It is a policy like the camera ones (``reset(seed)``, ``obs -> (L, 2)``) that also reads
``obs["sim_state"]`` (``needs_sim``), which :func:`real_sim.run_episode` provides.

Objectives (``objective``):

- ``"coverage"``: the sum of gym-pusht's rewards over the horizon, what a reward head predicts;
- ``"shaped"`` (default): the reward at the end of the horizon, minus ``w_pose`` x the final mean
  distance of the T's 8 corner keypoints to the goal's (per 100 world units), minus ``w_reach`` x
  the agent's distance to the block centroid beyond 60 units (per 100): with an 8-step horizon
  the coverage alone is flat (zero) wherever the block is far from the goal, which is most of
  the initial states, so the oracle needs the pose distance to be an upper reference.

The candidates run through :func:`real_sim.physics_step` (gym-pusht's step without the coverage,
observation and info it computes every step; bit for bit the same physics), and the coverage is
computed where the objective reads it. Costs, measured on one core of this machine (shared,
load average ~4 on 2 cores): a restore 0.8 ms, an action's physics 0.24 ms, a coverage 0.5 ms;
a candidate of the defaults (H = 8, shaped) ~3.3 ms, a decision (48 samples x 3 iterations)
0.65 s; replanning every 4 steps, an episode took 11.4 s on average (69 steps to success; see
docs/control.md). VP²'s setting (200 samples, H = 10, replanning every step) is
``OracleConfig(horizon=10, replan_every=1, cem=CEMConfig(samples=200))``: ~20x the cost per
executed step.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sampo.control.cem import CEMConfig, cem
from sampo.control.real_sim import coverage, make_env, physics_step, restore_state, reward
from sampo.data.pusht_detect import GOAL_POSE, WORLD
from sampo.data.pusht_policies import block_centroid

# the T's 8 corners in its body frame (gym-pusht's keypoint order)
T_KEYPOINTS = np.array(
    [[-60, 30], [60, 30], [60, 0], [-60, 0], [-15, 30], [-15, 120], [15, 120], [15, 30]], float
)


def keypoints(pose: np.ndarray) -> np.ndarray:
    """(..., 3) body pose (x, y, angle) -> (..., 8, 2) world keypoints of the T."""
    pose = np.asarray(pose, dtype=np.float64)
    c, s = np.cos(pose[..., 2:3]), np.sin(pose[..., 2:3])
    x, y = T_KEYPOINTS[:, 0], T_KEYPOINTS[:, 1]
    wx = pose[..., 0:1] + c * x - s * y
    wy = pose[..., 1:2] + s * x + c * y
    return np.stack([wx, wy], -1)


GOAL_KEYPOINTS = keypoints(GOAL_POSE)


def pose_distance(pose: np.ndarray) -> np.ndarray:
    """Mean distance (world units) of the T's keypoints at ``pose`` to the goal's."""
    return np.linalg.norm(keypoints(pose) - GOAL_KEYPOINTS, axis=-1).mean(-1)


@dataclass
class OracleConfig:
    horizon: int = 8
    replan_every: int = 4
    objective: str = "shaped"  # "shaped" or "coverage"
    w_pose: float = 1.0
    w_reach: float = 0.3
    cem: CEMConfig = field(default_factory=CEMConfig)

    def validate(self) -> None:
        if self.horizon < 1 or not 1 <= self.replan_every <= self.horizon:
            raise ValueError(f"oracle MPC: need 1 <= replan_every <= horizon, got {self}")
        if self.objective not in ("shaped", "coverage"):
            raise ValueError(f"oracle MPC: objective must be shaped or coverage: {self.objective}")
        self.cem.validate()


class OracleMPC:
    """CEM over absolute PD targets, scored by the true simulator (state cloning)."""

    needs_sim = True
    name = "oracle_mpc"

    def __init__(self, cfg: OracleConfig | None = None):
        self.cfg = cfg or OracleConfig()
        self.cfg.validate()
        self.model = make_env(obs_type="state")
        self.goal_centroid = block_centroid(GOAL_POSE)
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
            r = reward(coverage(m))
            pose = np.array([*m.block.position, m.block.angle])
            reach = np.linalg.norm(np.array(m.agent.position) - block_centroid(pose))
            out[i] = r
            if r < 1.0:
                out[i] -= cfg.w_pose * pose_distance(pose) / 100.0
                out[i] -= cfg.w_reach * max(0.0, reach - 60.0) / 100.0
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
        res = cem(
            lambda c: self._score(state, c),
            mean,
            np.zeros(2),
            np.full(2, WORLD),
            self.rng,
            cfg.cem,
        )
        self.plan = res.best
        self.decisions += 1
        self.evaluations += res.evaluations
        self.seconds += time.time() - t0
        return res.best[: cfg.replan_every].astype(np.float32)
