"""Writing one decoded source episode into the store (checks, relative actions, states)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from sampo.data.meta import DatasetMeta, EpisodeRecord
from sampo.data.store import first_bad_row, write_episode

if TYPE_CHECKING:
    from sampo.data.importers.base import EpisodeRef, ImportOptions, SourceEpisode


def _clean_name(key: str) -> str:
    return key.replace("/", "__")


def write_source_episode(
    out: Path,
    index: int,
    ref: EpisodeRef,
    ep: SourceEpisode,
    meta: DatasetMeta,
    opts: ImportOptions,
) -> EpisodeRecord:
    """Check one decoded episode against the store's metadata and write it: the action made
    relative to ``opts.relative_to`` (raw action kept as ``actions_raw``), the main state as
    ``state``, the other states and extras under their names."""
    frames = np.asarray(ep.frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(f"{ref.where}: frames are {frames.shape} {frames.dtype}, not (T, H, W, 3)")
    if tuple(frames.shape[1:]) != tuple(meta.image_shape):
        raise ValueError(
            f"{ref.where}: frames are {frames.shape[1]}x{frames.shape[2]}, earlier episodes "
            f"{meta.image_shape[0]}x{meta.image_shape[1]}; pass --resize N"
        )
    T = frames.shape[0]
    if T < 2:
        raise ValueError(f"{ref.where}: episode has {T} frame(s); at least 2 are needed")
    arrays: dict[str, np.ndarray | None] = {}
    actions = None
    if meta.action_dim:
        if ep.actions is None:
            raise ValueError(f"{ref.where}: no actions in this episode")
        raw = np.asarray(ep.actions, dtype=np.float32)
        if raw.ndim != 2 or raw.shape[0] not in (T - 1, T) or raw.shape[1] != meta.action_dim:
            raise ValueError(
                f"{ref.where}: field 'action' has shape {raw.shape}, expected "
                f"({T - 1} or {T}, {meta.action_dim}) for {T} frames"
            )
        if not np.isfinite(raw).all():
            raise ValueError(f"{ref.where}: field 'action' holds NaN or inf (row "
                             f"{first_bad_row(raw)})")  # fmt: skip
        raw = raw[: T - 1]
        actions = raw
        if opts.relative_to:
            if opts.relative_to not in ep.states:
                raise ValueError(f"{ref.where}: no field {opts.relative_to!r} (--relative-to)")
            state = np.asarray(ep.states[opts.relative_to], dtype=np.float32)
            actions = raw - state[: T - 1]
            arrays["actions_raw"] = raw
    for key, st in ep.states.items():
        st = np.asarray(st)
        if st.shape[0] != T:
            raise ValueError(f"{ref.where}: field {key!r} has {st.shape[0]} rows for {T} frames")
        if st.dtype.kind == "f" and not np.isfinite(st).all():
            raise ValueError(f"{ref.where}: field {key!r} holds NaN or inf (row "
                             f"{first_bad_row(st)})")  # fmt: skip
    if ep.states:
        main = opts.relative_to or next(iter(ep.states))
        arrays["state"] = np.asarray(ep.states[main], dtype=np.float32)
        for key, st in ep.states.items():
            if key != main:
                arrays[f"state.{_clean_name(key)}"] = np.asarray(st)
    if ep.rewards is not None:
        arrays["rewards"] = np.asarray(ep.rewards, dtype=np.float32)[: T - 1]
    for key, value in ep.extras.items():
        arrays[_clean_name(key)] = value
    return write_episode(out, index, frames, actions, instruction=ep.instruction, **arrays)
