"""``WorldModelVectorEnv``: N imagined environments stepped in one batched forward pass.

A ``gymnasium.vector.VectorEnv`` over one world model: every ``step`` generates the next frame of
all running environments in ONE batched renderer pass (:class:`~sampo.control.stepper.
LatentStepper`, or ``SampoStepper`` for a SAMPO model; incremental through each environment's
key/value cache) and decodes them in one batch. It behaves as ``SyncVectorEnv`` of N
:class:`~sampo.control.world_env.WorldModelEnv` with the same seeds (a test checks it):
``reset(seed=s)`` seeds environment i with ``s + i`` (or a list of seeds), each draws its contexts
and its sampling noise from its own stream, and the autoreset
mode is Gymnasium's (``metadata["autoreset_mode"]``):

- ``NEXT_STEP`` (the default, as in Gymnasium >= 1.0): an environment that ended is reset on the
  *next* ``step`` call, whose action for it is ignored; it returns the reset observation with
  reward 0 and ``terminated = truncated = False``;
- ``SAME_STEP``: it is reset within the step that ended it; ``info["final_obs"]`` /
  ``info["final_info"]`` hold the last observation and info of the finished episode;
- ``DISABLED``: the caller resets ended environments with
  ``reset(options={"reset_mask": mask})``; stepping one that ended is an error.

Reset options as for the single environment, either shared by all environments or per
environment: ``"episode"`` / ``"start"`` as sequences of N ints, ``"frames"`` (N, Tc, H, W, 3),
``"actions"`` (N, Tc-1, A) and ``"state"`` (N, P) with a leading axis of N.
"""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space, concatenate, create_empty_array

from sampo.control.pretrained import resolve_checkpoint
from sampo.control.world_env import noise_batch, step_info, step_outcome
from sampo.control.world_spec import WorldEnvConfig, WorldSpec, load_world

PER_ENV_ARRAYS = ("frames", "actions", "state")
PER_ENV_INTS = ("episode", "start")


class WorldModelVectorEnv(VectorEnv):
    """N copies of :class:`~sampo.control.world_env.WorldModelEnv` in one batch (module doc)."""

    def __init__(self, model, tokenizer, data, num_envs: int,
                 config: WorldEnvConfig | None = None,
                 autoreset_mode: str | AutoresetMode = AutoresetMode.NEXT_STEP,
                 render_mode: str | None = None, state_mean=None, state_std=None,
                 starts=None, **overrides) -> None:  # fmt: skip
        if (
            isinstance(num_envs, bool)
            or not isinstance(num_envs, (int, np.integer))
            or num_envs < 1
        ):
            raise ValueError(f"num_envs: must be a whole number >= 1, got {num_envs!r}")
        config = replace(config or WorldEnvConfig(), **overrides)
        self.world = WorldSpec(model, tokenizer, data, config, state_mean, state_std, starts)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode: must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.autoreset_mode = AutoresetMode(autoreset_mode)
        self.metadata = {
            "autoreset_mode": self.autoreset_mode,
            "render_modes": ["rgb_array"],
            "render_fps": float(self.world.meta.fps),
        }
        self.num_envs = n = int(num_envs)
        self.single_action_space = self.world.action_space()
        self.action_space = batch_space(self.single_action_space, n)
        self.single_observation_space = self.world.observation_space()
        self.observation_space = batch_space(self.single_observation_space, n)
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._slots: list[Any] = [None] * n
        self._frames: list[np.ndarray | None] = [None] * n
        self._obs: list[Any] = [None] * n
        self._steps = np.zeros(n, dtype=np.int64)
        self._ended = np.zeros(n, dtype=bool)

    @classmethod
    def from_pretrained(cls, checkpoint, data, num_envs: int, device: str = "cpu", **kwargs):
        model, tokenizer = load_world(resolve_checkpoint(checkpoint), device)
        return cls(model, tokenizer, data, num_envs, **kwargs)

    # ------------------------------------------------------------------ reset
    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        n = self.num_envs
        if seed is None:
            seeds = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(
                    f"seed: a list of seeds needs num_envs={n} entries, got {len(seeds)}"
                )
        options = dict(options or {})
        mask = options.pop("reset_mask", None)
        if mask is None:
            mask = np.ones(n, dtype=bool)
        mask = np.asarray(mask)
        if mask.dtype != np.bool_ or mask.shape != (n,) or not mask.any():
            raise ValueError(f"options['reset_mask']: need a bool array ({n},) with a True entry")
        infos: dict = {}
        for i in np.flatnonzero(mask):
            infos = self._add_info(
                infos, self._reset_one(int(i), seeds[i], self._options_of(options, int(i))), int(i)
            )
        return self._batch_obs(), infos

    def _options_of(self, options: dict, i: int) -> dict:
        n, out = self.num_envs, {}
        for key, value in options.items():
            if key in PER_ENV_INTS and value is not None and np.ndim(value) == 1:
                if len(value) != n:
                    raise ValueError(f"options[{key!r}]: needs {n} entries (one per environment)")
                value = value[i]
            elif key in PER_ENV_ARRAYS and value is not None:
                arr = np.asarray(value)
                single = {"frames": 4, "actions": 2, "state": 1}[key]
                if arr.ndim == single + 1:
                    if arr.shape[0] != n:
                        raise ValueError(f"options[{key!r}]: leading axis must be num_envs={n}")
                    value = arr[i]
            out[key] = value
        return out

    def _reset_one(self, i: int, seed: int | None, options: dict | None) -> dict:
        if seed is not None:
            self._rngs[i], _ = seeding.np_random(seed)
        elif self._rngs[i] is None:
            self._rngs[i], _ = seeding.np_random()
        ctx = self.world.pick_context(self._rngs[i], options)
        self._slots[i], pos = self.world.start(ctx)
        self._frames[i] = np.ascontiguousarray(ctx.frames[-1])
        self._obs[i] = self.world.observation(self._frames[i].copy(), pos)
        self._steps[i] = 0
        self._ended[i] = False
        return {"episode": ctx.episode, "start": ctx.start, "step": 0}

    # ------------------------------------------------------------------ step
    def step(self, actions):
        n, world = self.num_envs, self.world
        if any(s is None for s in self._slots):
            raise RuntimeError("WorldModelVectorEnv: call reset() before step()")
        acts = np.asarray(actions, dtype=np.float32)
        want = (n, world.meta.action_dim)
        if acts.shape != want:
            raise ValueError(f"actions: expected shape {want}, got {acts.shape}")
        rewards = np.zeros(n, dtype=np.float64)
        terms = np.zeros(n, dtype=bool)
        truncs = np.zeros(n, dtype=bool)
        infos: dict = {}
        reset_now = (
            self._ended.copy()
            if self.autoreset_mode == AutoresetMode.NEXT_STEP
            else np.zeros(n, bool)
        )
        if self.autoreset_mode == AutoresetMode.DISABLED and self._ended.any():
            raise ValueError(
                f"environments {np.flatnonzero(self._ended).tolist()} ended: reset them with "
                "reset(options={'reset_mask': mask}) (autoreset_mode=DISABLED)"
            )
        run = [i for i in range(n) if not reset_now[i]]
        step_infos: dict[int, dict] = {}
        if run:
            checked = [world.check_action(acts[i], f"actions[{i}]") for i in run]
            raw = np.stack([c[0] for c in checked])
            noise = noise_batch(world, [world.stepper.draw_noise(self._rngs[i]) for i in run])
            out = world.stepper.step([self._slots[i] for i in run], world.center(raw), noise)
            frames = world.stepper.decode(out.latents)
            for j, i in enumerate(run):
                self._slots[i] = out.slots[j]
                self._steps[i] += 1
                rewards[i], terms[i], truncs[i] = step_outcome(world, out, j, int(self._steps[i]))
                info = step_info(world, out, j, int(self._steps[i]), checked[j][1])
                self._frames[i] = frames[j]
                self._obs[i] = world.observation(frames[j].copy(), info.get("proprio"))
                step_infos[i] = info
        for i in range(n):
            if reset_now[i]:
                infos = self._add_info(infos, self._reset_one(i, None, None), i)
                continue
            info = step_infos[i]
            if self.autoreset_mode == AutoresetMode.SAME_STEP and (terms[i] or truncs[i]):
                infos = self._add_info(infos, {"final_obs": self._obs[i], "final_info": info}, i)
                info = self._reset_one(i, None, None)
            infos = self._add_info(infos, info, i)
        if self.autoreset_mode != AutoresetMode.SAME_STEP:
            self._ended = terms | truncs
        return self._batch_obs(), rewards, terms, truncs, infos

    # ------------------------------------------------------------------ helpers
    def _batch_obs(self):
        out = create_empty_array(self.single_observation_space, self.num_envs)
        return concatenate(self.single_observation_space, self._obs, out)

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        return tuple(f.copy() for f in self._frames)

    def close_extras(self, **kwargs) -> None:
        self._slots = [None] * self.num_envs
