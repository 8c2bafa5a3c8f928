"""The real context a reset of an imagined environment starts from (:class:`Context`), and the
checks of the reset options that give one: frames given by the caller, or an episode and start
of the store (:meth:`sampo.control.world_spec.WorldSpec.pick_context`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Context:
    """The real frames a reset starts from."""

    frames: np.ndarray  # (Tc, H, W, 3) uint8
    actions: np.ndarray | None  # (Tc-1, A) raw actions between them
    state: np.ndarray | None  # (P,) stored proprioceptive state of the last frame, if known
    episode: int = -1  # store episode index (-1: frames given by the caller)
    start: int = 0  # its first frame


RESET_KEYS = ("frames", "actions", "state", "episode", "start")


def check_reset_options(options: dict | None) -> dict:
    """The reset options of :meth:`WorldSpec.pick_context`, checked: only ``RESET_KEYS``;
    ``episode`` / ``start`` whole numbers, ``start`` only with ``episode``, not with ``frames``."""
    options = dict(options or {})
    unknown = sorted(set(options) - set(RESET_KEYS))
    if unknown:
        raise ValueError(f"options: unknown key(s) {unknown}; a reset takes {list(RESET_KEYS)}")
    for key in ("episode", "start"):
        value = options.get(key)
        if value is None:
            continue
        try:
            whole = not isinstance(value, bool) and float(value).is_integer()
        except (TypeError, ValueError):
            whole = False
        if not whole:
            raise ValueError(f"options[{key!r}]: must be a whole number, got {value!r}")
        options[key] = int(value)
    if options.get("frames") is not None:
        given = [k for k in ("episode", "start") if options.get(k) is not None]
        if given:
            raise ValueError(
                f"options: {given} pick a context of the store, 'frames' gives one; pass one kind"
            )
    elif options.get("start") is not None and options.get("episode") is None:
        raise ValueError("options['start']: needs options['episode'] (the start of which episode)")
    return options


def given_context(options: dict, image_shape: tuple, action_dim: int, proprio_dim: int) -> Context:
    """The context of ``options["frames"]`` / ``["actions"]`` / ``["state"]``, checked."""
    frames = np.asarray(options["frames"])
    if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != image_shape:
        raise ValueError(
            f"options['frames']: expected uint8 (Tc, {', '.join(map(str, image_shape))}), "
            f"got {frames.dtype} {frames.shape}"
        )
    tc = frames.shape[0]
    acts = options.get("actions")
    if tc > 1:
        if acts is None:
            raise ValueError(
                f"options['actions']: {tc} context frames need {tc - 1} actions between them"
            )
        acts = np.asarray(acts, dtype=np.float32)
        if acts.shape != (tc - 1, action_dim):
            raise ValueError(
                f"options['actions']: expected shape {(tc - 1, action_dim)}, got {acts.shape}"
            )
        if not np.isfinite(acts).all():
            raise ValueError("options['actions']: holds NaN or inf")
    state = options.get("state")
    if state is not None:
        state = np.asarray(state, dtype=np.float32)
        if state.shape != (proprio_dim,):
            raise ValueError(
                f"options['state']: expected shape ({proprio_dim},), got {state.shape}"
            )
    return Context(frames, acts if tc > 1 else None, state)
