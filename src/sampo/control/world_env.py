"""``WorldModelEnv``: a Gymnasium environment whose dynamics are a trained world model, SAMPO++
or the conference model SAMPO (``model.family=sampo``, stepped by :class:`~sampo.control.
sampo_stepper.SampoStepper`; it has no task heads) (the learned simulator of paper section III-F,
eq. 25-27).

- ``reset(seed, options)`` starts from real context frames: ``options={"episode": i, "start": t}``
  of the episode store, or ``{"frames": (Tc, H, W, 3) uint8, "actions": (Tc-1, A)}`` given by
  the caller (optionally ``"state"`` (P,)); without options, a random episode of ``split`` and a
  random start, drawn from the seeded ``np_random``. The first observation is the last real
  context frame.
- ``step(action)`` takes the action in the dataset's raw units (see
  :mod:`sampo.control.world_spec` for the checks and the clipping convention), generates the next
  latent pyramid with one incremental step of the model's key/value cache, and returns the
  decoded predicted frame (``uint8 (H, W, 3)``; with ``obs_type="pixels_agent_pos"`` a dict with
  ``"pixels"`` and ``"agent_pos"``, the proprioception head's estimate in stored-state units), the
  reward head's reward (0 without one), ``terminated`` once the success head's probability
  reaches ``success_threshold`` (never without one), ``truncated`` after ``max_episode_steps``,
  and ``info`` with ``latent`` (the base latent f^0 (C, h, w), which holds every scale, eq. 3),
  ``success_prob`` and ``proprio`` (where the model has those heads), ``action_clipped`` and
  ``step``.
- ``render()`` (``render_mode="rgb_array"``) returns the current frame.

The sampling noise of every step comes from ``np_random``, so a seeded episode is reproducible and
a :class:`~sampo.control.vector_env.WorldModelVectorEnv` of N copies equals N of these.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import torch

from sampo.control.pretrained import resolve_checkpoint
from sampo.control.stepper import StepOutput
from sampo.control.world_spec import WorldEnvConfig, WorldSpec, load_world


def step_info(spec: WorldSpec, out: StepOutput, i: int, step: int, clipped: bool) -> dict:
    """The ``info`` of environment ``i`` of a batched step."""
    info: dict = {
        "latent": out.latents[-1][i].cpu().numpy().astype(np.float32),
        "action_clipped": clipped,
        "step": step,
    }
    if out.success is not None:
        info["success_prob"] = float(out.success[i])
    if out.proprio is not None:
        info["proprio"] = spec.agent_pos(out.proprio[i])
    return info


def step_outcome(spec: WorldSpec, out: StepOutput, i: int, step: int) -> tuple[float, bool, bool]:
    """(reward, terminated, truncated) of environment ``i`` after its ``step``-th step."""
    cfg = spec.cfg
    reward = 0.0 if out.reward is None else float(out.reward[i])
    term = bool(
        cfg.terminate_on_success
        and out.success is not None
        and float(out.success[i]) >= cfg.success_threshold
    )
    return reward, term, step >= cfg.max_episode_steps


def noise_batch(spec: WorldSpec, draws: list[list[np.ndarray]]) -> list[torch.Tensor]:
    """Per-environment noise draws -> one ``(N, C, s, s)`` tensor per scale."""
    return [torch.from_numpy(np.stack([d[s] for d in draws])) for s in range(len(draws[0]))]


class WorldModelEnv(gym.Env):
    """A Gymnasium environment imagined by a world model (see the module doc).

    ``model`` / ``tokenizer``: a trained :class:`~sampo.world.WorldModel` and its tokenizer;
    ``data``: the episode store it was trained on (or its path, or its ``DatasetMeta``);
    ``config``: :class:`WorldEnvConfig` (keyword overrides of its fields are accepted too).
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, model, tokenizer, data, config: WorldEnvConfig | None = None,
                 render_mode: str | None = None, state_mean=None, state_std=None,
                 starts=None, **overrides) -> None:  # fmt: skip
        config = config or WorldEnvConfig()
        if overrides:
            from dataclasses import replace

            config = replace(config, **overrides)
        self.world = WorldSpec(model, tokenizer, data, config, state_mean, state_std, starts)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.metadata = {**self.metadata, "render_fps": float(self.world.meta.fps)}
        self.action_space = self.world.action_space()
        self.observation_space = self.world.observation_space()
        self._slot = None
        self._latest = None
        self._frame_stale = False
        self._frame: np.ndarray | None = None
        self._steps = 0

    @classmethod
    def from_pretrained(cls, checkpoint, data, device: str = "cpu", **kwargs) -> WorldModelEnv:
        """The environment of a saved world model (its directory, a ``sampo train`` run, or
        ``pretrained:NAME``)."""
        model, tokenizer = load_world(resolve_checkpoint(checkpoint), device)
        return cls(model, tokenizer, data, **kwargs)

    @property
    def config(self) -> WorldEnvConfig:
        return self.world.cfg

    # ------------------------------------------------------------------ gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        ctx = self.world.pick_context(self.np_random, options)
        self._slot, pos = self.world.start(ctx)
        self._frame = np.ascontiguousarray(ctx.frames[-1])
        self._frame_stale = False
        self._steps = 0
        info = {"episode": ctx.episode, "start": ctx.start, "step": 0}
        return self.world.observation(self._frame.copy(), pos), info

    def step(self, action):
        obs, rewards, term, trunc, info = self._advance([action], decode=True)
        return obs, rewards[0], term, trunc, info

    def step_chunk(self, actions, decode: str = "last"):
        """Execute an action chunk ``(L, A)`` (eq. 26), stopping early at the end of the episode,
        and decode only the last frame (``decode="last"``) or every frame (``"all"``).

        Returns ``(obs, rewards (l,), terminated, truncated, infos)`` with ``l <= L`` steps taken
        and ``infos`` one dict per step; ``obs`` is the last step's observation (with
        ``decode="all"`` also ``infos[k]["frame"]``)."""
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or actions.shape[0] < 1:
            raise ValueError(f"actions: expected a chunk (L, A), L >= 1, got shape {actions.shape}")
        if decode not in ("last", "all"):
            raise ValueError(f"decode: must be last|all, got {decode!r}")
        for k, a in enumerate(actions):  # the whole chunk before its first step
            self.world.check_action(a, f"actions[{k}]")
        rewards, infos = [], []
        obs, term, trunc = None, False, False
        for k in range(actions.shape[0]):
            last = k == actions.shape[0] - 1
            obs, r, term, trunc, info = self._advance([actions[k]], decode=decode == "all" or last)
            rewards.append(r[0])
            if decode == "all":
                info["frame"] = self._frame.copy()
            infos.append(info)
            if term or trunc:
                if obs is None:
                    obs = self._observe_current(info)
                break
        return obs, np.asarray(rewards, np.float64), term, trunc, infos

    def render(self):
        if self.render_mode == "rgb_array" and self._frame is not None:
            return self._frame.copy()
        return None

    # ------------------------------------------------------------------ internals
    def _advance(self, action_list, decode: bool):
        if self._slot is None:
            raise RuntimeError("WorldModelEnv: call reset() before step()")
        spec = self.world
        raw, clipped = spec.check_action(action_list[0])
        noise = noise_batch(spec, [spec.stepper.draw_noise(self.np_random)])
        out = spec.stepper.step([self._slot], spec.center(raw[None]), noise)
        self._slot = out.slots[0]
        self._steps += 1
        self._latest = out
        reward, term, trunc = step_outcome(spec, out, 0, self._steps)
        info = step_info(spec, out, 0, self._steps, clipped)
        obs = None
        self._frame_stale = True
        if decode:
            obs = self._observe_current(info)
        return obs, [reward], term, trunc, info

    def _observe_current(self, info: dict):
        if self._frame_stale:
            self._frame = self.world.stepper.decode(self._latest.latents)[0]
            self._frame_stale = False
        return self.world.observation(self._frame.copy(), info.get("proprio"))
