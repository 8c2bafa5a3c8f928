"""What ``sampo play`` runs: one world model shared by every connection (:class:`PlayWorld`) and
one imagined episode per connection (:class:`PlaySession`).

A session is a :class:`~sampo.control.world_env.WorldModelEnv` (one incremental key/value-cache
step of Algorithm 2 per frame, only the shown frame decoded) and, on PushT, the real gym-pusht
simulator driven by the same actions beside it.

On PushT (a dataset collected by :mod:`sampo.data.pusht`: actions ``a_t = target_t - agent_t``
in world units) the person gives a target point; the action is ``clip(target - agent)`` with the
agent's position read from the imagined frame by :mod:`sampo.data.pusht_detect` (what the person
sees; measured closer to the truth than the proprioception head, see docs/play.md), or by the
proprioception head (``agent="head"``), each the other's fallback. A reset starts from the real
simulator: its seeded initial frame and one held step are the context. The real simulator
executes the same action from its own agent position. Other action spaces take the action
values directly; a reset starts from a held-out episode of the store given with ``--data``.
"""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sampo.control.world_env import WorldModelEnv
from sampo.control.world_spec import WorldEnvConfig

MAX_RECORD_FRAMES = 3000  # five minutes at 10 frames/s
WORLD = 512.0


@dataclass
class PlayWorld:
    """The loaded model and what every session shares."""

    model: object
    tokenizer: object
    meta: object  # DatasetMeta
    store: object | None = None  # EpisodeStore for contexts (generic action spaces)
    state_mean: np.ndarray | None = None
    state_std: np.ndarray | None = None
    ode_steps: list[int] = field(default_factory=list)
    dtype: str | None = None
    name: str = ""
    agent: str = "detector"  # where the PushT agent position comes from: detector | head
    lock: threading.Lock = field(default_factory=threading.Lock)  # one model step at a time

    @property
    def pusht(self) -> bool:
        m = self.meta
        return str(m.source).startswith("gym-pusht") and list(m.action_names) == ["dx", "dy"]

    def spec(self) -> dict:
        """What the page needs to build its controls (no file-system paths)."""
        m = self.meta
        return {
            "type": "spec",
            "model": self.name,
            "mode": "pusht" if self.pusht else "actions",
            "action_names": list(m.action_names),
            "low": [float(x) for x in m.action_low],
            "high": [float(x) for x in m.action_high],
            "noop": None if m.noop_action is None else [float(x) for x in m.noop_action],
            "image_shape": list(m.image_shape),
            "fps": float(m.fps or 10.0),
            "ode_steps": list(self.ode_steps) or list(self.model.cfg.ode_steps),
            "real_available": self.pusht,
            "world": WORLD,
        }

    def env(self) -> WorldModelEnv:
        cfg = WorldEnvConfig(split="test", max_episode_steps=10**9, terminate_on_success=False,
                             ode_steps=list(self.ode_steps), dtype=self.dtype)  # fmt: skip
        data = self.store if self.store is not None else self.meta
        return WorldModelEnv(self.model, self.tokenizer, data, cfg,
                             state_mean=self.state_mean, state_std=self.state_std)  # fmt: skip


@dataclass
class StepResult:
    imagined: np.ndarray  # (H, W, 3) uint8
    real: np.ndarray | None
    action: np.ndarray  # raw units, as executed
    agent: np.ndarray | None  # the model's agent position (PushT), world units
    latency_ms: float  # the model's step (planner block, ODE, heads, decode)
    reward: float
    success: float | None
    step: int


class PlaySession:
    """One connection's imagined episode (and real simulator)."""

    def __init__(self, world: PlayWorld, real: bool = True) -> None:
        self.world = world
        self.env = world.env()
        self.real_on = bool(real and world.pusht)
        self.sim = None
        self.agent: np.ndarray | None = None  # model's estimate (PushT)
        self.frames: list[np.ndarray] = []  # recording
        self.recording = False
        self.steps = 0
        self.last: StepResult | None = None

    # ------------------------------------------------------------------ reset
    def reset(self, seed: int = 0) -> StepResult:
        w = self.world
        with w.lock:
            if w.pusht:
                frames, state = self._real_context(seed)
                opts = {"frames": frames, "actions": np.zeros((1, 2), np.float32), "state": state}
                frame, _ = self.env.reset(seed=seed, options=opts)
                self.agent = np.asarray(state, np.float64)
                real = frames[-1]
            else:
                frame, _ = self.env.reset(seed=seed)
                real = None
        self.steps = 0
        noop = w.meta.noop_action or [0.0] * w.meta.action_dim
        self.last = StepResult(frame, real, np.asarray(noop, np.float32), self._agent(), 0.0,
                               0.0, None, 0)  # fmt: skip
        self._record(self.last)
        return self.last

    def _real_context(self, seed: int) -> tuple[np.ndarray, np.ndarray]:
        """Two real frames (the seeded initial state, then one held step) and the agent."""
        from sampo.control.real_sim import make_env

        if self.sim is None:
            self.sim = make_env(int(self.world.meta.image_shape[0]))
        obs, _ = self.sim.reset(seed=seed)
        first = obs["pixels"]
        obs, *_ = self.sim.step(np.asarray(obs["agent_pos"], np.float64))  # hold: a = 0
        return np.stack([first, obs["pixels"]]).astype(np.uint8), np.asarray(
            obs["agent_pos"], np.float32
        )

    # ------------------------------------------------------------------ step
    def action_for(self, target=None, values=None) -> np.ndarray:
        """The raw action for a PushT target (world units) or explicit values."""
        m = self.world.meta
        lo, hi = np.asarray(m.action_low, np.float64), np.asarray(m.action_high, np.float64)
        if target is not None and self.agent is not None:
            a = np.asarray(target, np.float64) - self.agent
        elif values is not None:
            a = np.asarray(values, np.float64)
        else:
            a = np.asarray(m.noop_action or np.zeros(m.action_dim), np.float64)
        return np.clip(a, lo, hi).astype(np.float32)

    def step(self, target=None, values=None) -> StepResult:
        if self.last is None:
            self.reset()
        a = self.action_for(target, values)
        with self.world.lock:
            t0 = time.perf_counter()
            frame, reward, _term, _trunc, info = self.env.step(a)
            latency = (time.perf_counter() - t0) * 1e3
        if self.world.pusht:
            self._update_agent(frame, info)
        real = self.real_step(a) if self.real_on else None
        self.steps += 1
        self.last = StepResult(frame, real, a, self._agent(), latency, float(reward),
                               info.get("success_prob"), self.steps)  # fmt: skip
        self._record(self.last)
        return self.last

    def _update_agent(self, frame: np.ndarray, info: dict) -> None:
        """The agent's position for the next action: read from the imagined frame (the detector,
        or the proprioception head with ``agent="head"``), the other source when the first has
        none, else the last known."""
        from sampo.data.pusht_detect import detect

        head = info.get("proprio")
        found = [lambda: detect(frame).agent, lambda: head]
        if self.world.agent == "head":
            found.reverse()
        for get in found:
            pos = get()
            if pos is not None and np.isfinite(pos).all():
                self.agent = np.clip(np.asarray(pos, np.float64), 0.0, WORLD)
                return

    def real_step(self, a: np.ndarray) -> np.ndarray | None:
        """The real simulator's next frame under the raw action ``a`` (a PD target at the agent's
        own position plus ``a``); None without a real simulator."""
        if self.sim is None:
            return None
        u = self.sim.unwrapped
        target = np.clip(np.asarray(u.agent.position, np.float64) + a, 0.0, WORLD)
        obs, *_ = self.sim.step(target)
        return obs["pixels"]

    def _agent(self) -> list[float] | None:
        return None if self.agent is None else [float(x) for x in self.agent]

    # ------------------------------------------------------------------ recording
    def _record(self, r: StepResult) -> None:
        if not self.recording or len(self.frames) >= MAX_RECORD_FRAMES:
            return
        from sampo.apps.annotate import panel, side_by_side

        panels = [panel(r.imagined, f"imagined  t={r.step}", 4, f"{r.latency_ms:.0f} ms")]
        if r.real is not None:
            panels.append(panel(r.real, f"real  t={r.step}", 4))
        self.frames.append(side_by_side(panels))

    def start_recording(self) -> None:
        self.frames, self.recording = [], True
        if self.last is not None:
            self._record(self.last)

    def stop_recording(self) -> tuple[bytes, int]:
        """The recording as mp4 bytes (and its frame count); written through a private
        temporary folder that is removed at once."""
        import tempfile

        from sampo.core.media import save_video

        self.recording = False
        frames, self.frames = self.frames, []
        if not frames:
            return b"", 0
        shapes = {f.shape for f in frames}
        if len(shapes) > 1:  # the real panel was switched on or off: pad to one size
            h = max(s[0] for s in shapes)
            w = max(s[1] for s in shapes)
            frames = [np.pad(f, ((0, h - f.shape[0]), (0, w - f.shape[1]), (0, 0))) for f in frames]
        with tempfile.TemporaryDirectory(prefix="sampo-play-") as tmp:
            path = save_video(np.stack(frames), Path(tmp) / "session.mp4",
                              fps=float(self.world.meta.fps or 10.0))  # fmt: skip
            return path.read_bytes(), len(frames)

    def close(self) -> None:
        if self.sim is not None:
            self.sim.close()
            self.sim = None
