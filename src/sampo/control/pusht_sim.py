"""The real ``gym-pusht`` simulator at first hand: the environment (:func:`make_env`), its state
saved and restored (:func:`clone_state` / :func:`restore_state`), one action's physics without
the scoring (:func:`physics_step`), a scene placed exactly (:func:`set_scene`), and gym-pusht's
coverage and reward. :mod:`sampo.control.real_sim` runs policies' episodes on top of it.

State cloning copies the whole pymunk space through pymunk's own pickling (bodies, shapes,
cached contacts with their impulses), so a planner can branch from the current state
(:mod:`sampo.control.oracle_mpc`). Restoring one state twice gives identical runs, and a state
saved without contacts continues bit for bit as the original. With contacts it is close but not
exact: Chipmunk solves simultaneous contacts in the order its rebuilt spatial index finds them,
which a copy does not keep. Measured on 20 contact states of the scripted pusher's episodes, the
largest deviation over the next 8 steps: 0 in 6, under 0.01 world units in 8 more, 0.2-1.4 in
4, 5.6 and 20 in the last two (a push that slips one way instead of the other).
"""

from __future__ import annotations

import copy
import io
import pickle
from dataclasses import dataclass
from typing import Any

import numpy as np
from pymunk.vec2d import Vec2d


def make_env(image_size: int = 96, obs_type: str = "pixels_agent_pos"):
    """The unwrapped gym-pusht environment (episode length is the caller's business)."""
    import gym_pusht  # noqa: F401  (registers the environment)
    import gymnasium as gym

    if image_size < 8:
        raise ValueError(f"image_size must be >= 8, got {image_size}")
    kw = {"observation_width": image_size, "observation_height": image_size}
    return gym.make(
        "gym_pusht/PushT-v0", obs_type=obs_type, render_mode="rgb_array", **kw
    ).unwrapped


@dataclass
class SimState:
    """A saved gym-pusht state: the pickled pymunk objects (space with bodies, shapes, contacts;
    agent; block; block shapes) and the env's extras."""

    data: bytes
    goal_pose: np.ndarray
    last_action: Any
    n_contact_points: int
    agent: np.ndarray  # agent position (for readers that need no restore)


class _Pickler(pickle.Pickler):
    """Pickles the env's pymunk objects; the env itself (the collision callback is bound to it)
    becomes a reference, filled in with the target env on restore."""

    def __init__(self, f, env):
        super().__init__(f, protocol=pickle.HIGHEST_PROTOCOL)
        self.env = env

    def persistent_id(self, obj):
        return "env" if obj is self.env else None


class _Unpickler(pickle.Unpickler):
    def __init__(self, f, env):
        super().__init__(f)
        self.env = env

    def persistent_load(self, pid):
        return self.env


def clone_state(env) -> SimState:
    u = env.unwrapped
    buf = io.BytesIO()
    _Pickler(buf, u).dump((u.space, u.agent, u.block, u._block_shapes))
    return SimState(
        buf.getvalue(),
        np.array(u.goal_pose),
        copy.copy(u._last_action),
        u.n_contact_points,
        np.array(u.agent.position),
    )


def restore_state(env, state: SimState) -> None:
    """Put ``state`` into ``env`` (the env it came from or another gym-pusht env); reusable."""
    u = env.unwrapped
    space, agent, block, shapes = _Unpickler(io.BytesIO(state.data), u).load()
    for body in space.bodies:
        # pymunk unpickles a body's position before its centre of gravity, which leaves
        # Chipmunk's internal centre (p) off by the rotated offset until the next step moves the
        # body there: set the position again now that the centre is right
        body.position = tuple(body.position)
    u.space, u.agent, u.block, u._block_shapes = space, agent, block, shapes
    u.goal_pose = np.array(state.goal_pose)
    u._last_action = copy.copy(state.last_action)
    u.n_contact_points = state.n_contact_points


def physics_step(env, action: np.ndarray) -> None:
    """gym-pusht's ``step`` without its coverage, observation and info: the PD controller and
    the physics for one action (1 / (dt x control_hz) substeps), bit for bit the same state."""
    u = env.unwrapped
    u._last_action = action
    u.n_contact_points = 0
    for _ in range(int(1 / (u.dt * u.control_hz))):
        acc = u.k_p * (action - u.agent.position) + u.k_v * (Vec2d(0, 0) - u.agent.velocity)
        u.agent.velocity += acc * u.dt
        u.space.step(u.dt)


def set_scene(env, agent: np.ndarray, block_pose: np.ndarray) -> None:
    """Reset to the agent position and block body pose (x, y, angle) exactly, at rest.

    gym-pusht's ``reset_to_state`` sets the position before the angle, and the angle turns the
    block about its centre of gravity, so the block does not end where it was asked; here the angle
    is set first."""
    u = env.unwrapped
    agent, block_pose = np.asarray(agent, float), np.asarray(block_pose, float)
    if agent.shape != (2,) or block_pose.shape != (3,) or not np.all(np.isfinite(block_pose)):
        raise ValueError(
            f"set_scene: need agent (2,) and block_pose (3,), got {agent} {block_pose}"
        )
    u.reset()

    def place() -> None:
        u.agent.position = agent.tolist()
        u.agent.velocity = (0.0, 0.0)
        u.block.angle = float(block_pose[2])
        u.block.position = block_pose[:2].tolist()
        u.block.velocity, u.block.angular_velocity = (0.0, 0.0), 0.0

    place()
    u.space.step(u.dt)  # as gym-pusht's reset does, so the state takes effect
    # a contact of the random reset pose is still cached for that step, and its impulse nudges
    # the block (by up to ~0.1 px); placing again after the step leaves the asked pose exactly
    place()
    for body in (u.agent, u.block):  # the shapes' world geometry (what render draws) was cached
        for shape in body.shapes:  # at the step, before the second placing: update it
            shape.cache_bb()


def hold_still(env, obs: dict, steps: int) -> tuple[list[np.ndarray], dict]:
    """Hold the agent still for ``steps`` simulator steps (its own position as the target: the
    no-op command) from the observation ``obs``: (the ``steps + 1`` frames, ``obs`` first; the
    last observation)."""
    frames = [obs["pixels"]]
    for _ in range(steps):
        obs, *_ = env.step(np.array(env.agent.position))
        frames.append(obs["pixels"])
    return frames, obs


def coverage(env) -> float:
    """The share of the goal T that the block covers (gym-pusht's own computation)."""
    return float(env.unwrapped._get_coverage())


# gym-pusht's success_threshold, and the coverage at which its reward saturates
SUCCESS_THRESHOLD = 0.95


def reward(cov: float, threshold: float = SUCCESS_THRESHOLD) -> float:
    """gym-pusht's reward: coverage over the success threshold, clipped to [0, 1]."""
    return float(np.clip(cov / threshold, 0.0, 1.0))
