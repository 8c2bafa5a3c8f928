"""PushT policies that see only what a camera gives them (issue 12's ranking set; ours).

Every policy maps an observation ``{"pixels": (H, W, 3) uint8, "agent_pos": (2,) optional}`` to
a chunk of ``L`` actions ``(L, 2)`` in gym-pusht's raw action units: absolute PD targets in the
512x512 world, in [0, 512]. It finds the agent and the T block with the colour-based detector
(:mod:`sampo.data.pusht_detect`); where ``agent_pos`` is given (proprioception) it is used for
the agent instead of the detection. The goal pose is gym-pusht's fixed one (the task's
definition, also drawn in the frame). No policy reads the simulator's state, so the same policy
runs in the real simulator and inside a world model.

Policies, best first (measured real-sim scores in docs/control.md):

- ``pose_pusher``: the pose-aware pusher (:mod:`sampo.control.pusht_pose_pusher`), which moves
  and turns the T onto the goal from the detected centroid and angle;
- ``pose_pusher_noise25`` / ``pose_pusher_noise60``: the same with Gaussian noise of 25 / 60
  world units (std per axis) on every command;
- ``centroid_pusher``: the data collection's scripted pusher
  (:class:`sampo.data.pusht_policies.Pusher`: go behind the block, push its centroid toward the
  goal's; it ignores the angle) on the detected scene;
- ``random``: smooth random motion (the data's OU process on the command);
- ``hold``: stay where the agent is; the command carries ``jitter`` (std, world units, per axis;
  0.5 by default, as the data's ``CollectConfig.hold_jitter``, inside the near-null tolerance of
  2 units) of noise, as a real controller's would (issue 11: a no-op command is never exactly
  zero).

Within a chunk (executed open loop, eq. 25-26) each step's command is computed on the policy's
own prediction of the scene: the agent follows gym-pusht's PD controller (:func:`agent_step`,
exact for the agent, with the velocity carried over from the policy's previous chunk), each
command is bounded by ``max_command`` per axis (the data's bound), and the block moves only when
pushed, as a disc of radius ``contact`` (60 units) shoved ahead of the agent. A frame where the
block is not found gives a hold chunk (for the policies that need the block); an unknown agent
repeats the last target (the centre of the workspace if none).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sampo.control.pusht_pose_pusher import PosePush
from sampo.data.pusht_detect import GOAL_POSE, WORLD, DetectConfig, detect
from sampo.data.pusht_policies import Pusher, RandomMotion, SceneState, block_centroid

# gym-pusht's agent controller: a PD law (k_p = 100, k_v = 20) on a kinematic disc, 10 substeps
# of 10 ms per action; the block never pushes the agent back, so this is exact for the agent.
PD_GAINS, SUBSTEPS, DT = (100.0, 20.0), 10, 0.01


def agent_step(
    pos: np.ndarray, vel: np.ndarray, target: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """The agent's position and velocity after one action towards ``target``."""
    kp, kv = PD_GAINS
    p, v = np.array(pos, dtype=np.float64), np.array(vel, dtype=np.float64)
    for _ in range(SUBSTEPS):
        v = v + (kp * (target - p) - kv * v) * DT
        p = p + v * DT
    return p, v


CAMERA_POLICIES = (
    "pose_pusher",
    "pose_pusher_noise25",
    "pose_pusher_noise60",
    "centroid_pusher",
    "random",
    "hold",
)


@dataclass
class PolicyConfig:
    chunk: int = 8  # L, actions per observation
    max_command: float = 100.0  # bound of |target - agent| per axis and step (the data's)
    detect: DetectConfig = field(default_factory=DetectConfig)


class CameraPolicy:
    """Base: perceive the frame, then roll :meth:`command` (one step's relative command) through
    the policy's own prediction of the scene to fill the chunk."""

    name = "camera"
    contact = 60.0  # within a chunk, the block is predicted as a disc of this radius pushed ahead
    needs_block = True  # without a block in sight the policy holds still

    def __init__(self, cfg: PolicyConfig | None = None):
        self.cfg = cfg or PolicyConfig()
        if self.cfg.chunk < 1:
            raise ValueError(f"policy {self.name}: chunk must be >= 1, got {self.cfg.chunk}")
        self.goal = block_centroid(GOAL_POSE)
        self.reset(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.last_target: np.ndarray | None = None
        self.vel = np.zeros(2)  # the agent's velocity as the policy's own model predicts it
        self._reset()

    def _reset(self) -> None:
        pass

    def command(self, scene: SceneState) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def predict_block(self, block: np.ndarray, agent: np.ndarray) -> np.ndarray:
        """The block centroid after the agent moved to ``agent``: a disc of radius ``contact``
        shoved ahead when the agent comes closer than that."""
        gap = block - agent
        dist = float(np.linalg.norm(gap))
        if 1e-6 < dist < self.contact:
            return agent + gap * (self.contact / dist)
        return block

    def perceive(self, obs: dict[str, Any]) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Agent and block centroid in world units from the observation (None when not found)."""
        if not isinstance(obs, dict) or "pixels" not in obs:
            raise ValueError(f"policy {self.name}: observation must be a dict with 'pixels'")
        det = detect(np.asarray(obs["pixels"]), self.cfg.detect)
        agent = det.agent if det.agent_visible else None
        if obs.get("agent_pos") is not None:
            agent = np.asarray(obs["agent_pos"], dtype=np.float64).reshape(2)
            if not np.all(np.isfinite(agent)):
                raise ValueError(f"policy {self.name}: agent_pos is not finite: {agent}")
        block = det.block if det.block_visible else None
        self.block_angle = float(det.block_angle) if det.block_visible else None
        return agent, block

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        agent, block = self.perceive(obs)
        L, m = self.cfg.chunk, self.cfg.max_command
        if agent is None:  # lost: keep the last target
            last = self.last_target if self.last_target is not None else np.full(2, WORLD / 2)
            self.last_target = last
            return np.repeat(last[None], L, axis=0).astype(np.float32)
        self.anchor = agent.copy()
        out = np.empty((L, 2))
        pos, vel = agent.copy(), self.vel.copy()
        if block is not None:
            block = block.copy()
        for k in range(L):
            if block is None and self.needs_block:
                cmd = self.anchor - pos
            else:
                scene = SceneState(pos.copy(), (pos if block is None else block).copy(), self.goal)
                cmd = np.clip(self.command(scene), -m, m)
            out[k] = np.clip(pos + cmd, 0.0, WORLD)
            pos, vel = agent_step(pos, vel, out[k])
            if block is not None:
                block = self.predict_block(block, pos)
        self.vel = vel
        self.last_target = out[-1].copy()
        return out.astype(np.float32)


class PusherPolicy(CameraPolicy):
    """The data's scripted pusher on the detected scene, with optional command noise."""

    def __init__(
        self, noise: float = 0.0, cfg: PolicyConfig | None = None, name: str = "centroid_pusher"
    ):
        self.noise, self.name = float(noise), name
        super().__init__(cfg)

    def _reset(self) -> None:
        self.pusher = Pusher(self.rng, noise=self.noise)

    def command(self, scene: SceneState) -> np.ndarray:
        return self.pusher(scene)


class PosePusherPolicy(CameraPolicy):
    """The pose-aware pusher (:mod:`sampo.control.pusht_pose_pusher`) on the detected block
    pose, with optional command noise."""

    def __init__(
        self, noise: float = 0.0, cfg: PolicyConfig | None = None, name: str = "pose_pusher"
    ):
        self.noise, self.name = float(noise), name
        super().__init__(cfg)

    def _reset(self) -> None:
        self.rule = PosePush(self.rng, noise=self.noise)

    def command(self, scene: SceneState) -> np.ndarray:
        return self.rule(scene, self.block_angle)

    def predict_block(self, block: np.ndarray, agent: np.ndarray) -> np.ndarray:
        """While pushing a contact, the push model moves and turns the block (angle kept in
        ``block_angle``); otherwise the disc model."""
        moved = self.rule.predict(block, self.block_angle, agent)
        if moved is None:
            return super().predict_block(block, agent)
        block, self.block_angle = moved
        return block


class RandomPolicy(CameraPolicy):
    """Smooth random motion; uses only the agent's position (to steer away from the walls)."""

    name = "random"
    needs_block = False

    def _reset(self) -> None:
        self.motion = RandomMotion(self.rng)

    def command(self, scene: SceneState) -> np.ndarray:
        return self.motion(scene)


class HoldPolicy(CameraPolicy):
    """Stay put: every target is the agent's position at the chunk's start plus ``jitter`` (world
    units, std per axis)."""

    name = "hold"
    needs_block = False

    def __init__(self, jitter: float = 0.5, cfg: PolicyConfig | None = None):
        if jitter < 0:
            raise ValueError(f"policy hold: jitter must be >= 0, got {jitter}")
        self.jitter = float(jitter)
        super().__init__(cfg)

    def command(self, scene: SceneState) -> np.ndarray:
        noise = self.rng.normal(0.0, self.jitter, size=2) if self.jitter else 0.0
        return self.anchor + noise - scene.agent


def make_camera_policy(
    name: str, cfg: PolicyConfig | None = None, hold_jitter: float = 0.5
) -> CameraPolicy:
    """One of :data:`CAMERA_POLICIES` by name."""
    if name == "pose_pusher":
        return PosePusherPolicy(0.0, cfg, name)
    if name == "pose_pusher_noise25":
        return PosePusherPolicy(25.0, cfg, name)
    if name == "pose_pusher_noise60":
        return PosePusherPolicy(60.0, cfg, name)
    if name == "centroid_pusher":
        return PusherPolicy(0.0, cfg, name)
    if name == "random":
        return RandomPolicy(cfg)
    if name == "hold":
        return HoldPolicy(hold_jitter, cfg)
    raise ValueError(f"unknown PushT policy {name!r}; choose from {', '.join(CAMERA_POLICIES)}")
