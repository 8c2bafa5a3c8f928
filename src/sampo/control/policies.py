"""Policies for closed-loop execution (paper eq. 25) and adapters for the ones users already have.

A :class:`Policy` maps the latest observation to an action *chunk* ``(L, A)`` in the
environment's raw action units: ``act(observation) -> (L, A)`` (or one action ``(A,)``, which
the closed loop holds for the whole chunk), with ``reset()`` at the start of
an episode and an optional ``observe(action, observation)`` hook that the closed loop calls after
every executed step (for policies that keep their own history, such as the MPC controller).
The same policy object runs in the real simulator and inside the world model.

Adapters:

- :class:`CallablePolicy`: a plain function ``obs -> action (A,)`` or ``-> chunk (L, A)`` (a
  plain function given as the policy is wrapped in one);
- :class:`GymPolicy`: a Gymnasium-style policy with ``predict(obs, state=None,
  episode_start=None, deterministic=True) -> (action, state)`` (the Stable-Baselines3
  convention), keeping its recurrent state across calls;
- :class:`LeRobotPolicy`: a LeRobot-style policy with ``select_action(batch) -> (1, A)`` and
  ``reset()``, fed a batch with ``observation.image`` (float ``(1, 3, H, W)`` in [0, 1]) and
  ``observation.state`` (float ``(1, P)``).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import numpy as np


@runtime_checkable
class Policy(Protocol):
    def reset(self) -> None: ...

    def act(self, observation: Any) -> np.ndarray: ...


def as_chunk(action, action_dim: int | None = None, where: str = "policy") -> np.ndarray:
    """An action ``(A,)`` or a chunk ``(L, A)`` -> float32 ``(L, A)``; errors name ``where``."""
    a = np.asarray(action, dtype=np.float32)
    if a.ndim == 1:
        a = a[None]
    if a.ndim != 2 or a.shape[0] < 1:
        raise ValueError(f"{where}: expected an action (A,) or a chunk (L, A), got shape {a.shape}")
    if action_dim is not None and a.shape[1] != action_dim:
        raise ValueError(f"{where}: expected {action_dim}-dimensional actions, got shape {a.shape}")
    return a


def pixels_of(observation) -> np.ndarray:
    """The RGB frame ``uint8 (H, W, 3)`` of an observation (an array or a dict with
    ``"pixels"``)."""
    if isinstance(observation, dict):
        if "pixels" not in observation:
            raise ValueError(
                f"observation: a dict observation needs 'pixels', has {sorted(observation)}"
            )
        observation = observation["pixels"]
    return np.asarray(observation)


class CallablePolicy:
    """``fn(observation) -> action (A,) or chunk (L, A)``; ``reset_fn`` is called on reset."""

    def __init__(self, fn: Callable[[Any], Any], reset_fn: Callable[[], None] | None = None,
                 action_dim: int | None = None) -> None:  # fmt: skip
        self.fn, self.reset_fn, self.action_dim = fn, reset_fn, action_dim

    def reset(self) -> None:
        if self.reset_fn is not None:
            self.reset_fn()

    def act(self, observation) -> np.ndarray:
        """The function's chunk ``(L, A)``, or its one action ``(A,)`` as it is (held for the
        chunk by the closed loop)."""
        out = self.fn(observation)
        chunk = as_chunk(out, self.action_dim, "policy function")
        return chunk[0] if np.ndim(out) == 1 else chunk


class GymPolicy:
    """A ``predict``-style policy; ``chunk`` > 1 repeats the predicted action (its natural use is
    ``chunk=1``, one query per step)."""

    def __init__(self, policy, deterministic: bool = True, chunk: int = 1) -> None:
        if not callable(getattr(policy, "predict", None)):
            raise TypeError(
                "policy: a Gymnasium-style policy needs predict(obs, state, episode_start, ...)"
            )
        if chunk < 1:
            raise ValueError(f"chunk: must be >= 1, got {chunk}")
        self.policy, self.deterministic, self.chunk = policy, deterministic, chunk
        self._state, self._start = None, True

    def reset(self) -> None:
        self._state, self._start = None, True

    def act(self, observation) -> np.ndarray:
        out = self.policy.predict(
            observation, state=self._state, episode_start=np.array([self._start]),
            deterministic=self.deterministic,
        )  # fmt: skip
        if not isinstance(out, tuple) or len(out) != 2:
            got = f"shape {np.shape(out)}" if hasattr(out, "shape") else type(out).__name__
            raise TypeError(
                "policy.predict: must return (action, state), the Stable-Baselines3 convention "
                f"(state None for a stateless policy); got {got}"
            )
        action, self._state = out
        self._start = False
        a = as_chunk(action, where="policy.predict")
        return np.repeat(a, self.chunk, axis=0) if a.shape[0] == 1 else a


class LeRobotPolicy:
    """A LeRobot-style policy: ``select_action(batch)`` returns the next action ``(1, A)`` (from
    its own queue of predicted actions, re-planning when the queue is empty) and ``reset()``
    clears that queue. A chunk of ``chunk`` actions is ``chunk`` calls on the chunk's first
    observation; with the policy's ``n_action_steps == chunk`` it re-plans exactly at the chunk
    boundaries, as eq. 25 does.

    ``transform(action, observation) -> action``: maps the policy's action to the environment's
    raw units (e.g. an absolute target to the dataset's relative command); identity by default.
    """

    def __init__(self, policy, chunk: int = 1, image_key: str = "observation.image",
                 state_key: str = "observation.state", device: str = "cpu",
                 transform: Callable | None = None) -> None:  # fmt: skip
        if not callable(getattr(policy, "select_action", None)):
            raise TypeError("policy: a LeRobot-style policy needs select_action(batch) and reset()")
        if chunk < 1:
            raise ValueError(f"chunk: must be >= 1, got {chunk}")
        self.policy, self.chunk = policy, chunk
        self.image_key, self.state_key, self.device = image_key, state_key, device
        self.transform = transform

    def reset(self) -> None:
        reset = getattr(self.policy, "reset", None)
        if callable(reset):
            reset()

    def batch(self, observation) -> dict:
        """The LeRobot observation batch of one observation."""
        import torch

        img = torch.from_numpy(np.ascontiguousarray(pixels_of(observation)))
        if img.dtype != torch.uint8 or img.dim() != 3 or img.shape[-1] != 3:
            raise ValueError(
                f"observation: expected uint8 pixels (H, W, 3), got {img.dtype} {tuple(img.shape)}"
            )
        batch = {self.image_key: (img.permute(2, 0, 1).float() / 255.0)[None].to(self.device)}
        if isinstance(observation, dict) and observation.get("agent_pos") is not None:
            state = np.asarray(observation["agent_pos"], dtype=np.float32)
            batch[self.state_key] = torch.from_numpy(state)[None].to(self.device)
        return batch

    def act(self, observation) -> np.ndarray:
        import torch

        batch = self.batch(observation)
        out = []
        with torch.no_grad():
            for _ in range(self.chunk):
                a = self.policy.select_action(batch)
                if hasattr(a, "detach"):  # float() first: numpy has no bfloat16
                    a = a.detach().float().cpu().numpy()
                a = np.asarray(a, np.float32)
                if a.ndim == 2 and a.shape[0] == 1:
                    a = a[0]
                if a.ndim != 1:
                    raise ValueError(
                        "policy.select_action: expected one action (1, A) or (A,), got shape "
                        f"{a.shape}"
                    )
                out.append(
                    a
                    if self.transform is None
                    else np.asarray(self.transform(a, observation), np.float32)
                )
        return as_chunk(np.stack(out), where="policy.select_action")
