"""PushT policies that see only what a camera gives them (issue 12's ranking set; ours).

Every policy maps an observation ``{"pixels": (H, W, 3) uint8, "agent_pos": (2,) optional}`` to
a chunk of ``L`` actions ``(L, 2)`` in gym-pusht's raw action units: absolute PD targets in the
512x512 world, in [0, 512]. It finds the agent and the T block with the colour-based detector
(:mod:`sampo.data.pusht_detect`); where ``agent_pos`` is given (proprioception) it is used for
the agent instead of the detection. The goal pose is gym-pusht's fixed one (the task's
definition, also drawn in the frame). No policy reads the simulator's state, so the same policy
runs in the real simulator and inside a world model.

Policies, best first (their real-sim scores are in docs/control.md):

- ``pusher``: the scripted pusher of the data collection
  (:class:`sampo.data.pusht_policies.Pusher`: go behind the block, push its centroid toward the
  goal's) on the detected scene;
- ``pusher_noise25`` / ``pusher_noise60``: the same with Gaussian noise of 25 / 60 world units
  (std per axis) on every command;
- ``random``: smooth random motion (the data's OU process on the command);
- ``hold``: stay where the agent is; the command carries ``jitter`` (std, world units, per axis) of
  noise, as a real controller's would (issue 11: the data's no-op should not be an exact zero).

Within a chunk the policy assumes the agent reaches each target it commanded (at most
``max_command`` units per axis and step, the data's bound) and the block stays put; chunk
execution is open loop (eq. 25-26). A frame where the block is not found gives a hold chunk at
the agent; an unknown agent repeats the last target (the centre of the workspace if none).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sampo.data.pusht_detect import GOAL_POSE, WORLD, DetectConfig, detect
from sampo.data.pusht_policies import Pusher, RandomMotion, SceneState, block_centroid

CAMERA_POLICIES = ("pusher", "pusher_noise25", "pusher_noise60", "random", "hold")


@dataclass
class PolicyConfig:
    chunk: int = 8  # L, actions per observation
    max_command: float = 100.0  # bound of |target - agent| per axis and step (the data's)
    detect: DetectConfig = field(default_factory=DetectConfig)


class CameraPolicy:
    """Base: perceive the frame, then :meth:`command` gives the relative command for one step."""

    name = "camera"

    def __init__(self, cfg: PolicyConfig | None = None):
        self.cfg = cfg or PolicyConfig()
        if self.cfg.chunk < 1:
            raise ValueError(f"policy {self.name}: chunk must be >= 1, got {self.cfg.chunk}")
        self.goal = block_centroid(GOAL_POSE)
        self.reset(0)

    def reset(self, seed: int | None = None) -> None:
        self.rng = np.random.default_rng(seed)
        self.last_target: np.ndarray | None = None
        self._reset()

    def _reset(self) -> None:
        pass

    def command(self, scene: SceneState) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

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
        return agent, block

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        agent, block = self.perceive(obs)
        L, m = self.cfg.chunk, self.cfg.max_command
        if agent is None:
            last = self.last_target if self.last_target is not None else np.full(2, WORLD / 2)
            out = np.repeat(last[None], L, axis=0)
        elif block is None:
            out = np.repeat(agent[None], L, axis=0)
        else:
            out = np.empty((L, 2))
            pos = agent.copy()
            for k in range(L):
                cmd = np.clip(self.command(SceneState(pos.copy(), block, self.goal)), -m, m)
                pos = np.clip(pos + cmd, 0.0, WORLD)  # the target, and where the agent will be
                out[k] = pos
        self.last_target = out[-1].copy()
        return out.astype(np.float32)


class PusherPolicy(CameraPolicy):
    """The data's scripted pusher on the detected scene, with optional command noise."""

    def __init__(self, noise: float = 0.0, cfg: PolicyConfig | None = None, name: str = "pusher"):
        self.noise, self.name = float(noise), name
        super().__init__(cfg)

    def _reset(self) -> None:
        self.pusher = Pusher(self.rng, noise=self.noise)

    def command(self, scene: SceneState) -> np.ndarray:
        return self.pusher(scene)


class RandomPolicy(CameraPolicy):
    """Smooth random motion; uses only the agent's position (to steer away from the walls)."""

    name = "random"

    def _reset(self) -> None:
        self.motion = RandomMotion(self.rng)

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        agent, _ = self.perceive(obs)
        if agent is None:
            agent = self.last_target if self.last_target is not None else np.full(2, WORLD / 2)
        m, pos, out = self.cfg.max_command, agent.copy(), []
        for _ in range(self.cfg.chunk):
            cmd = np.clip(self.motion(SceneState(pos.copy(), pos, self.goal)), -m, m)
            pos = np.clip(pos + cmd, 0.0, WORLD)
            out.append(pos.copy())
        self.last_target = out[-1].copy()
        return np.asarray(out, dtype=np.float32)


class HoldPolicy(CameraPolicy):
    """Stay put: every target is the agent's position plus ``jitter`` (world units, std per axis)."""

    name = "hold"

    def __init__(self, jitter: float = 0.5, cfg: PolicyConfig | None = None):
        if jitter < 0:
            raise ValueError(f"policy hold: jitter must be >= 0, got {jitter}")
        self.jitter = float(jitter)
        super().__init__(cfg)

    def __call__(self, obs: dict[str, Any]) -> np.ndarray:
        agent, _ = self.perceive(obs)
        if agent is None:
            agent = self.last_target if self.last_target is not None else np.full(2, WORLD / 2)
        noise = self.rng.normal(0.0, self.jitter, size=(self.cfg.chunk, 2)) if self.jitter else 0.0
        out = np.clip(agent[None] + noise, 0.0, WORLD)
        self.last_target = agent.copy()
        return np.asarray(out, dtype=np.float32)


def make_camera_policy(
    name: str, cfg: PolicyConfig | None = None, hold_jitter: float = 0.5
) -> CameraPolicy:
    """One of :data:`CAMERA_POLICIES` by name."""
    if name == "pusher":
        return PusherPolicy(0.0, cfg, name)
    if name == "pusher_noise25":
        return PusherPolicy(25.0, cfg, name)
    if name == "pusher_noise60":
        return PusherPolicy(60.0, cfg, name)
    if name == "random":
        return RandomPolicy(cfg)
    if name == "hold":
        return HoldPolicy(hold_jitter, cfg)
    raise ValueError(f"unknown PushT policy {name!r}; choose from {', '.join(CAMERA_POLICIES)}")
