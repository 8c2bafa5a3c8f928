"""What an imagined environment is made of, shared by :class:`~sampo.control.world_env.
WorldModelEnv` and its vector form: the trained world model and tokenizer, the dataset they were
trained on (its metadata gives the action bounds and the normaliser training used; its episodes
give real context frames), the Gymnasium spaces, the action checks and the choice of the context
a reset starts from.

Actions are taken in the dataset's raw units and bounds (``action_space`` is the Box of
``meta.action_low .. action_high``); they are centred as in training,
``ā = norm(a) - norm(a_∅)`` (:class:`sampo.data.actions.ActionNormalizer`). A wrong shape or a
NaN / inf action is refused (ValueError); an action outside the bounds is clipped to them, the
convention of Gymnasium's ``ClipAction`` wrapper and of its continuous-control environments, and
``info["action_clipped"]`` says so.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from gymnasium import spaces

from sampo.control.loading import load_world  # noqa: F401  (re-exported)
from sampo.control.reset_context import Context, check_reset_options, given_context
from sampo.control.stepper import make_stepper
from sampo.core.config import ConfigError
from sampo.data.actions import ActionNormalizer
from sampo.data.meta import DatasetMeta
from sampo.data.state import StateNormalizer
from sampo.data.store import EpisodeStore
from sampo.tokenizer.frames import check_frames_fit
from sampo.world.config import DTYPES, SOLVERS
from sampo.world.training_data import action_meta

OBS_TYPES = ("pixels", "pixels_agent_pos")


@dataclass
class WorldEnvConfig:
    split: str | None = "test"  # episodes a reset without options draws from (None: all)
    context: int = 2  # real frames a reset starts from (Tc)
    max_episode_steps: int = 100  # truncated after this many imagined steps
    success_threshold: float = 0.5  # terminated once the success head's probability reaches it
    terminate_on_success: bool = True
    obs_type: str = "pixels"  # pixels | pixels_agent_pos (needs the proprioception head)
    ode_steps: list[int] = field(default_factory=list)  # per scale; empty: the model's
    solver: str | None = None  # euler | heun; None: the model's
    dtype: str | None = None  # auto | float32 | bfloat16; None: the model's inference_dtype

    def validate(self) -> None:
        if self.context < 1:
            raise ConfigError(f"env.context: must be >= 1, got {self.context}")
        if self.max_episode_steps < 1:
            raise ConfigError(f"env.max_episode_steps: must be >= 1, got {self.max_episode_steps}")
        if not 0.0 <= self.success_threshold <= 1.0:
            raise ConfigError(
                f"env.success_threshold: must be in [0, 1], got {self.success_threshold}"
            )
        if self.obs_type not in OBS_TYPES:
            raise ConfigError(
                f"env.obs_type: must be one of {'|'.join(OBS_TYPES)}, got {self.obs_type!r}"
            )
        for key, allowed in (("solver", SOLVERS), ("dtype", DTYPES)):
            value = getattr(self, key)
            if value is not None and value not in allowed:
                raise ConfigError(
                    f"env.{key}: must be one of {'|'.join(allowed)} (or None: the model's), "
                    f"got {value!r}"
                )


class WorldSpec:
    """Model, tokenizer, dataset and settings of an imagined environment (see the module doc).

    ``data``: the episode store (or its path) the model was trained on, or just its
    :class:`DatasetMeta` (then every reset must pass ``frames`` in its options).
    ``starts(rng, Tc) -> Context``: the context of a reset without options where no store is
    given (e.g. :class:`sampo.control.pusht_starts.PushTStarts`, a real simulator's start).
    ``state_mean`` / ``state_std`` (P,): how the proprioception head's output maps back to the
    stored state, ``q * std + mean``; by default the statistics training normalised it with:
    those the model carries (``model.proprio_stats``, set by :func:`load_world` for a shipped
    model), else the :class:`sampo.data.state.StateNormalizer` of the store's ``train`` split,
    else (no store, or no state in it) the identity, with a warning where the observation
    holds ``agent_pos``. A model that records its tokenizer's fingerprint
    (``model.tokenizer_fingerprint``, set on loading) refuses another tokenizer.
    """

    def __init__(self, model, tokenizer, data, cfg: WorldEnvConfig | None = None,
                 state_mean=None, state_std=None, starts=None) -> None:  # fmt: skip
        self.cfg = cfg = cfg or WorldEnvConfig()
        cfg.validate()
        mcfg = model.cfg
        if not mcfg.action_conditioned:
            raise ValueError(
                "model: action-free world model (action_conditioned=false): an environment needs "
                "an action-conditioned model"
            )
        if isinstance(data, (str, Path)):
            data = EpisodeStore.open(data)
        self.store = data if isinstance(data, EpisodeStore) else None
        meta = data.meta if isinstance(data, EpisodeStore) else data
        if not isinstance(meta, DatasetMeta):
            raise TypeError(
                f"data: expected an EpisodeStore, its path or a DatasetMeta, got {type(data)}"
            )
        self.meta = meta
        if meta.action_free:
            raise ValueError("data: the dataset is action-free; an environment needs actions")
        if meta.action_dim != mcfg.action_dim:
            raise ValueError(
                f"data: the dataset has {meta.action_dim}-dimensional actions, the model "
                f"model.action_dim={mcfg.action_dim}"
            )
        where = self.store.root / "meta.json" if self.store is not None else "data"
        check_frames_fit(tokenizer, meta.image_shape, where)  # before a reset could fail on it
        if tuple(tokenizer.scales) != tuple(mcfg.scales):
            raise ValueError(
                f"tokenizer: scales {tuple(tokenizer.scales)} differ from the model's "
                f"{tuple(mcfg.scales)}"
            )
        want = getattr(model, "tokenizer_fingerprint", None)
        have = tokenizer.fingerprint() if want else None
        if want and have != want:
            raise ValueError(
                f"tokenizer: fingerprint {have}, but the model was trained with tokenizer "
                f"{want}; pass the tokenizer saved with the model (load_world)"
            )
        if cfg.obs_type == "pixels_agent_pos" and model.heads.proprio is None:
            raise ValueError(
                "env.obs_type=pixels_agent_pos needs a proprioception head (model.proprio_dim > 0)"
            )
        self.model, self.tokenizer, self.starts = model, tokenizer, starts
        # the bounds and a_∅ of the model's training data, whichever store gives the contexts
        self.actions = action_meta(model, meta, where)
        self.normalizer = ActionNormalizer.from_meta(self.actions)
        self.stepper = make_stepper(
            model, tokenizer, list(cfg.ode_steps) or None, cfg.solver, cfg.dtype
        )
        self.image_shape = tuple(int(x) for x in meta.image_shape)
        self.proprio_dim = int(mcfg.proprio_dim)
        p = self.proprio_dim
        if state_mean is None and state_std is None and p:
            state_mean, state_std = getattr(model, "proprio_stats", None) or (None, None)
            norm = self._store_state_norm() if state_mean is None and self.store else None
            if norm is not None:
                state_mean, state_std = norm.mean, norm.std
            if state_mean is None and cfg.obs_type == "pixels_agent_pos":
                warnings.warn(
                    "agent_pos: no state statistics (no store with a state, none carried by the "
                    "model, none given): the proprioception head's output is reported in its "
                    "normalised units; pass state_mean / state_std",
                    stacklevel=3,
                )
        self.state_mean = (
            np.zeros(p, np.float32) if state_mean is None else np.asarray(state_mean, np.float32)
        )
        self.state_std = (
            np.ones(p, np.float32) if state_std is None else np.asarray(state_std, np.float32)
        )
        if self.state_mean.shape != (p,) or self.state_std.shape != (p,):
            raise ValueError(f"state_mean / state_std: need shape ({p},) (model.proprio_dim)")
        self.episode_ids = [] if self.store is None else self.store.episode_ids(cfg.split)
        if self.store is not None and not self.episode_ids:
            raise ValueError(f"{self.store.root}: split {cfg.split!r} holds no episodes")

    def _store_state_norm(self) -> StateNormalizer | None:
        """The statistics training normalised the state with (its ``train`` split), if the
        store keeps a state of the head's size."""
        first = self.store.episode(self.store.indices[0]) if len(self.store) else None
        if first is None or first.state is None or first.state.shape[-1] != self.proprio_dim:
            return None
        return StateNormalizer.from_store(self.store, "train")

    # ------------------------------------------------------------------ spaces
    def action_space(self) -> spaces.Box:
        m = self.actions
        low, high = np.asarray(m.action_low, np.float32), np.asarray(m.action_high, np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def observation_space(self) -> spaces.Space:
        pixels = spaces.Box(0, 255, self.image_shape, dtype=np.uint8)
        if self.cfg.obs_type == "pixels":
            return pixels
        pos = spaces.Box(-np.inf, np.inf, (self.proprio_dim,), dtype=np.float32)
        return spaces.Dict({"pixels": pixels, "agent_pos": pos})

    def observation(self, frame: np.ndarray, agent_pos: np.ndarray | None):
        if self.cfg.obs_type == "pixels":
            return frame
        return {"pixels": frame, "agent_pos": np.asarray(agent_pos, np.float32)}

    # ------------------------------------------------------------------ actions
    def check_action(self, action, where: str = "action") -> tuple[np.ndarray, bool]:
        """Raw action -> (clipped raw action (A,), whether it was clipped)."""
        a = np.asarray(action, dtype=np.float32)
        want = (self.meta.action_dim,)
        if a.shape != want:
            raise ValueError(f"{where}: expected shape {want}, got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"{where}: holds NaN or inf ({a.tolist()})")
        lo, hi = (
            np.asarray(self.actions.action_low, np.float32),
            np.asarray(self.actions.action_high, np.float32),
        )
        clipped = np.clip(a, lo, hi)
        return clipped, bool(np.any(clipped != a))

    def center(self, raw: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(self.normalizer.center(raw), np.float32))

    def agent_pos(self, proprio: torch.Tensor | None) -> np.ndarray | None:
        """Head output ``(..., P)`` -> stored-state units."""
        if proprio is None:
            return None
        q = proprio.detach().float().cpu().numpy()
        return (q * self.state_std + self.state_mean).astype(np.float32)

    # ------------------------------------------------------------------ contexts
    def pick_context(self, rng: np.random.Generator, options: dict | None) -> Context:
        """The context of a reset: ``options["frames"]`` (Tc, H, W, 3) uint8 with
        ``options["actions"]`` (Tc-1, A) raw (and optionally ``options["state"]`` (P,)); or
        ``options["episode"]`` of the store with ``options["start"]`` (default 0); or, without
        either, an episode of the split and a start drawn from the environment's ``rng``. Any
        other key, ``start`` without ``episode``, or both kinds at once, is an error."""
        options = check_reset_options(options)
        if options.get("frames") is not None:
            return given_context(options, self.image_shape, self.meta.action_dim,
                                 self.proprio_dim)  # fmt: skip
        if self.store is None:
            if self.starts is not None and options.get("episode") is None:
                return self.starts(rng, self.cfg.context)
            raise ValueError(
                "options: no episode store was given, so reset needs options['frames']"
            )
        tc = self.cfg.context
        if options.get("episode") is None:
            ep = int(self.episode_ids[int(rng.integers(len(self.episode_ids)))])
            length = self.store.episode(ep).frames.shape[0]
            if length < tc:
                raise ValueError(
                    f"{self.store.root}: episode {ep} has {length} frames, fewer than "
                    f"env.context={tc}"
                )
            start = int(rng.integers(length - tc + 1))
        else:
            ep, start = options["episode"], options.get("start") or 0
        try:
            episode = self.store.episode(ep)
        except KeyError:
            raise ValueError(f"options['episode']: {self.store.root} has no episode {ep}") from None
        length = len(episode)
        if not 0 <= start <= length - tc:
            raise ValueError(
                f"options['start']: {start} leaves no {tc} context frames in episode {ep} "
                f"of {length}"
            )
        sl = slice(start, start + tc)
        acts = (
            None if episode.actions is None else np.array(episode.actions[start : start + tc - 1])
        )
        state = None
        if episode.state is not None and episode.state.shape[-1] == self.proprio_dim:
            state = np.array(episode.state[start + tc - 1], dtype=np.float32)
        return Context(np.array(episode.frames[sl]), acts, state, ep, start)

    def start(self, ctx: Context):
        """Encode and plan a context: ``(slot, agent_pos of its last frame or None)``."""
        pyr = self.stepper.encode(ctx.frames[None])
        acts = None
        if ctx.actions is not None and len(ctx.actions):
            acts = self.center(ctx.actions)[None]
        slot = self.stepper.start(pyr, acts)
        pos = ctx.state
        if pos is None and self.proprio_dim:
            est = self.stepper.context_proprio(slot, pyr)
            if est is None and self.cfg.obs_type == "pixels_agent_pos":
                raise ValueError(
                    "options['state']: a one-frame context gives the proprioception head "
                    "nothing to "
                    "read; pass the state of that frame (or two or more frames)"
                )
            pos = None if est is None else self.agent_pos(est)[0]
        return slot, pos
