"""Behaviour policies for collecting PushT data, mixable by weight.

Each policy returns a *relative* command: the displacement (in simulator pixels, 512x512 workspace)
from the agent's current position to its PD target, so the zero command means "hold still".

- ``random``: smooth random motion (an Ornstein-Uhlenbeck process on the command);
- ``pusher``: a scripted pusher that goes behind the T block (relative to the goal) and pushes it
  toward the goal;
- ``noisy_pusher``: the pusher with Gaussian noise on its command;
- ``hold``: the no-op command (stationary segments), with the small jitter a real controller's
  command carries (N(0, jitter^2) per axis, in simulator pixels; a_null stays 0). Without it,
  every near-null step would be exactly zero, where ACVF's residual vanishes by construction and
  the no-op metrics (eq. 18, 32) would measure nothing;
- ``reach`` (ours): stand still for a few steps, then steer to a random nearby point (the PD
  target held at that point, as a person steers in ``sampo play``), and again. Its moves start
  from rest, as the episodes of policy ranking, MPC and play do. The other policies move
  smoothly, so their command follows the agent's motion, and a standing start under a large
  command is rare without them (0.7 % of the quickstart data's training transitions).

An episode is a sequence of segments, each run by one policy drawn by weight, so that every
episode mixes free motion, contact-rich pushes and stationary segments.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Centroid of the T block in its body frame (bar 120x30 above a 30x90 stem; gym-pusht geometry).
BLOCK_CENTROID = (0.0, 40.7)
POLICIES = ("random", "pusher", "noisy_pusher", "hold", "reach")  # new ones go last (seeds)


@dataclass
class SceneState:
    agent: np.ndarray  # (2,) agent position
    block: np.ndarray  # (2,) block centroid
    goal: np.ndarray  # (2,) goal centroid


def _rotate(v: tuple[float, float], angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1]])


def block_centroid(pose: np.ndarray) -> np.ndarray:
    """Centroid of the T from its body pose (x, y, angle)."""
    return np.asarray(pose[:2], dtype=np.float64) + _rotate(BLOCK_CENTROID, float(pose[2]))


class RandomMotion:
    """Smooth random motion: an OU process on the relative command."""

    def __init__(self, rng: np.random.Generator, sigma: float = 18.0, theta: float = 0.25):
        self.rng, self.sigma, self.theta = rng, sigma, theta
        self.cmd = rng.normal(0.0, 30.0, size=2)

    def __call__(self, s: SceneState) -> np.ndarray:
        self.cmd += -self.theta * self.cmd + self.rng.normal(0.0, self.sigma, size=2)
        # steer back toward the middle of the workspace near the walls
        self.cmd += 0.1 * np.clip(256.0 - s.agent, -150, 150) * (np.abs(s.agent - 256.0) > 200)
        return self.cmd.copy()


class Pusher:
    """Go behind the block (opposite the goal), then push through its centroid toward the goal."""

    def __init__(self, rng: np.random.Generator, standoff: float = 75.0, noise: float = 0.0):
        self.rng, self.standoff, self.noise = rng, standoff, noise
        self.side = float(rng.choice([-1.0, 1.0]))

    def __call__(self, s: SceneState) -> np.ndarray:
        to_goal = s.goal - s.block
        dist = np.linalg.norm(to_goal)
        d = to_goal / dist if dist > 1e-6 else np.array([1.0, 0.0])
        behind = s.block - self.standoff * d
        rel = s.agent - s.block
        along = float(rel @ d)
        if np.linalg.norm(s.agent - behind) < 25.0 or (
            along < -0.6 * self.standoff and abs(rel @ np.array([-d[1], d[0]])) < 30
        ):
            target = s.block + 40.0 * d  # push through the centroid
        elif along > -0.4 * self.standoff:
            # on the wrong side: go around the block, sideways first
            perp = np.array([-d[1], d[0]]) * self.side
            target = s.block + 1.4 * self.standoff * perp - 0.5 * self.standoff * d
        else:
            target = behind
        cmd = target - s.agent
        if self.noise > 0:
            cmd = cmd + self.rng.normal(0.0, self.noise, size=2)
        return cmd


class Hold:
    def __init__(self, rng: np.random.Generator, jitter: float = 0.0) -> None:
        self.rng, self.jitter = rng, float(jitter)

    def __call__(self, s: SceneState) -> np.ndarray:
        if self.jitter <= 0:
            return np.zeros(2)
        return self.rng.normal(0.0, self.jitter, size=2)


class Reach:
    """Stand still for 2 to 4 steps, then steer for 3 to 8 steps to a point up to ``reach``
    away (the PD target held there), and again; points stay ``margin`` from the walls. Standing
    commands carry the hold policy's jitter."""

    def __init__(self, rng: np.random.Generator, jitter: float = 0.0, reach: float = 150.0,
                 margin: float = 40.0) -> None:  # fmt: skip
        self.rng, self.reach, self.margin, self.hold = rng, reach, margin, Hold(rng, jitter)
        self.target: np.ndarray | None = None
        self.left = int(rng.integers(2, 5))  # standing steps first

    def __call__(self, s: SceneState) -> np.ndarray:
        if self.left == 0:
            if self.target is None:  # go
                off = self.rng.uniform(-self.reach, self.reach, size=2)
                self.target = np.clip(s.agent + off, self.margin, 512.0 - self.margin)
                self.left = int(self.rng.integers(3, 9))
            else:  # stand
                self.target, self.left = None, int(self.rng.integers(2, 5))
        self.left -= 1
        return self.hold(s) if self.target is None else self.target - s.agent


def make_policy(name: str, rng: np.random.Generator, hold_jitter: float = 0.0):
    if name == "random":
        return RandomMotion(rng)
    if name == "pusher":
        return Pusher(rng)
    if name == "noisy_pusher":
        return Pusher(rng, noise=25.0)
    if name == "hold":
        return Hold(rng, hold_jitter)
    if name == "reach":
        return Reach(rng, hold_jitter)
    raise ValueError(f"unknown behaviour policy {name!r}; choose from {POLICIES}")
