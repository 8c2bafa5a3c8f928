"""What every importer shares: options, the streaming import loop, resume, actions and metadata.

An importer (one module per format) says what the source holds (:meth:`Importer.info`), lists its
episodes cheaply (:meth:`Importer.refs`, no pixel decoded) and decodes one episode at a time
(:meth:`Importer.load`). :func:`run_import` writes each episode into the store as soon as it is
decoded (never the whole dataset in memory), skips the episodes an interrupted run already wrote,
and finalises ``meta.json`` (bounds, no-op a_∅, statistics, splits) once all are there.

Actions (paper section III-D): with ``relative_to=KEY`` the stored action is
``a_t - state_KEY[t]`` (the raw action kept beside it as ``actions_raw``), and commanding the
current state is the no-op, so a_∅ = 0 is explicit; ``noop=[...]`` gives an explicit a_∅;
otherwise a_∅ is estimated as the median action over stationary steps (frames that do not
change, :func:`sampo.data.actions.estimate_noop`), or marked absent when too few are found. The
metadata's ``info.actions`` says which was done.
"""

from __future__ import annotations

import dataclasses
import itertools
import json
import math
import time
import warnings
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.core.io import atomic_write_json
from sampo.data.importers.finalize import finalize_import
from sampo.data.importers.media import resize_frame
from sampo.data.importers.write import write_source_episode
from sampo.data.meta import DatasetMeta, EpisodeRecord
from sampo.data.store import (
    EpisodeStore,
    clean_partial_episodes,
    episode_name,
    existing_store_complete,
    read_meta,
    write_meta,
)
from sampo.data.summary import dataset_summary


@dataclass
class ImportOptions:
    """The flags every importer takes (and a few that only some formats read)."""

    resize: int | None = None  # centre-crop to a square, then resize to N x N
    camera: str | None = None  # which view, where a dataset has several
    limit: int | None = None  # import only the first N episodes
    relative_to: str | None = None  # store action - state[KEY], keep the raw action beside it
    noop: list[float] | None = None  # explicit a_∅ in stored action units
    fps: float | None = None  # override the frame rate (for sources that do not record it)
    test_split: str = "test"  # the source split that becomes sampo's "test" split
    split: str | None = None  # put every episode in this split (a held-out release: "test")
    test_list: str | None = None  # file naming the test episodes, one per line (RoboNet)
    action_key: str | None = None  # which action field (RLDS, LeRobot)
    action_dim: int | None = None  # pad with zeros / truncate actions to this dimension (RoboNet)
    max_length: int | None = None  # split longer episodes into pieces (1X segments)
    tolerance: float = 1e-3  # seconds between a parquet timestamp and its video frame (LeRobot)
    still_threshold: float = 1.0  # mean |o_{t+1} - o_t| (0..255) below which a step is still
    noop_min_steps: int = 20  # fewer stationary steps than this: a_∅ absent
    val_fraction: float = 0.1
    test_fraction: float = 0.1
    seed: int = 0

    def validate(self) -> None:
        if self.resize is not None and self.resize < 8:
            raise ValueError(f"--resize must be >= 8, got {self.resize}")
        if self.limit is not None and self.limit < 1:
            raise ValueError(f"--limit must be >= 1, got {self.limit}")
        if self.max_length is not None and self.max_length < 2:
            raise ValueError(f"--max-length must be >= 2, got {self.max_length}")
        if self.fps is not None and not (math.isfinite(self.fps) and self.fps > 0):
            raise ValueError(f"--fps must be a positive number, got {self.fps}")
        if self.action_dim is not None and self.action_dim < 1:
            raise ValueError(f"--action-dim must be >= 1, got {self.action_dim}")
        if self.split is not None and self.split not in ("train", "val", "test"):
            raise ValueError(f"--split must be train, val or test, got {self.split!r}")


@dataclass
class SourceInfo:
    """What a source holds, known before any frame is decoded."""

    source: str  # e.g. "BAIR robot pushing (softmotion30_44k)"
    fps: float
    action_dim: int  # raw action dimension, 0 for action-free data
    action_names: list[str] = field(default_factory=list)
    state_dims: dict[str, int] = field(default_factory=dict)  # state key -> dimension
    cameras: list[str] = field(default_factory=list)
    camera: str | None = None  # the view imported
    info: dict[str, Any] = field(default_factory=dict)  # format-specific facts for meta.info
    fps_recorded: bool = False  # the source itself records ``fps`` (not the format's usual rate)
    # a_∅ the source records with its provenance ("explicit" | "estimated"): sampo's own LeRobot
    # export; used unless --noop or --relative-to say otherwise
    noop: list[float] | None = None
    noop_source: str | None = None
    # the action bounds the source records (sampo's own export: the store's declared bounds, which
    # actions are normalised with); kept where the actions lie within them
    action_bounds: tuple[list[float], list[float]] | None = None


@dataclass
class EpisodeRef:
    """One episode of the source, located but not decoded."""

    key: str  # stable name in the source, e.g. "test/traj_0_to_255.tfrecords#3"
    where: str  # what an error message names (file, record)
    split: str | None = None  # the source's split, when it has one
    payload: Any = None  # whatever the importer needs to load it


@dataclass
class SourceEpisode:
    """One decoded episode: frames already resized, actions raw."""

    frames: np.ndarray  # (T, H, W, 3) uint8
    actions: np.ndarray | None = None  # (T-1, A) or (T, A)
    states: dict[str, np.ndarray] = field(default_factory=dict)  # key -> (T, P)
    instruction: str | None = None
    rewards: np.ndarray | None = None  # (T-1,) or (T,)
    extras: dict[str, np.ndarray] = field(default_factory=dict)


class Importer:
    """Base class of the format readers; see the module docstring."""

    name = ""

    def __init__(self, src: str | Path, opts: ImportOptions):
        self.src = Path(src)
        self.opts = opts
        if not self.src.exists():
            raise FileNotFoundError(f"{self.src}: source not found")
        if (self.src / "meta.json").is_file() and (self.src / "episodes").is_dir():
            raise ValueError(
                f"{self.src}: already a sampo episode store (meta.json, episodes/); give it to "
                "the other commands as --data, no import needed"
            )

    def info(self) -> SourceInfo:
        raise NotImplementedError

    def refs(self) -> Iterator[EpisodeRef]:
        raise NotImplementedError

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        raise NotImplementedError

    def close(self) -> None:
        """Release open files (called once the import is over)."""

    def run(self, out: str | Path, progress: bool = True) -> dict[str, Any]:
        """Import into the store at ``out`` (:func:`run_import`)."""
        return run_import(self, out, progress)

    # helpers for subclasses
    def resize(self, frame: np.ndarray) -> np.ndarray:
        return resize_frame(frame, self.opts.resize)

    @property
    def min_side(self) -> int | None:
        """The short side a decoded image needs (``--resize``; None: full size)."""
        return self.opts.resize

    def pick_camera(
        self, cameras: list[str], default: str, where: str, requested: str | None = None
    ) -> str:
        """``requested`` (default: ``--camera``), else ``default``; must be one of ``cameras``."""
        cam = requested or self.opts.camera or default
        if cam not in cameras:
            raise ValueError(f"{where}: no camera {cam!r} (has {', '.join(cameras) or 'none'})")
        return cam


def import_settings(fmt: str, src: Path, opts: ImportOptions) -> dict[str, Any]:
    return {"format": fmt, "src": str(src.resolve()), **dataclasses.asdict(opts)}


def run_import(importer: Importer, out: str | Path, progress: bool = True) -> dict[str, Any]:
    """Import every episode of ``importer`` into the store at ``out``; returns the summary.

    Rerunning the same command resumes an interrupted import (episodes already complete in the
    store are kept and not decoded again) or returns at once when the store is complete."""
    opts, out = importer.opts, Path(out)
    opts.validate()
    settings = import_settings(importer.name, importer.src, opts)
    t0 = time.time()
    if existing_store_complete(out, "import", settings, "a store imported with other settings"):
        return dataset_summary(EpisodeStore.open(out))
    src_info = importer.info()
    if opts.camera and not src_info.cameras:
        raise ValueError(f"{importer.src}: format {importer.name!r} has one view; drop --camera")
    refs = list(itertools.islice(importer.refs(), opts.limit))
    if not refs:
        raise ValueError(f"{importer.src}: no episodes found for format {importer.name!r}")
    if opts.split:
        for ref in refs:
            ref.split = opts.split if opts.split != "test" else opts.test_split
    meta = _base_meta(importer, src_info, settings)
    if (out / "meta.json").exists():
        meta.image_shape = read_meta(out).image_shape
        write_meta(out, meta)
    clean_partial_episodes(out)
    records: list[EpisodeRecord] = []
    bar = tqdm(total=len(refs), desc=f"import {importer.name}", unit="ep", disable=not progress)
    frames_written = 0
    try:
        for i, ref in enumerate(refs):
            info_path = out / "episodes" / episode_name(i) / "episode.json"
            if info_path.exists():
                length = json.loads(info_path.read_text())["length"]
                records.append(EpisodeRecord(index=i, length=length, name=episode_name(i)))
                bar.update(1)
                continue
            ep = importer.load(ref)
            if not (out / "meta.json").exists():
                meta.image_shape = tuple(int(x) for x in ep.frames.shape[1:])
                write_meta(out, meta)
            records.append(write_source_episode(out, i, ref, ep, meta, opts))
            frames_written += len(ep.frames)
            bar.update(1)
            bar.set_postfix(frames=frames_written)
    finally:
        bar.close()
        importer.close()
    finalize_import(out, meta, records, refs, opts, src_info)
    summary = dataset_summary(EpisodeStore.open(out))
    seconds = time.time() - t0
    summary["import_seconds"] = round(seconds, 2)
    summary["frames_per_second"] = round(frames_written / max(seconds, 1e-9), 1)
    atomic_write_json(out / "summary.json", summary)
    return summary


def _base_meta(importer: Importer, s: SourceInfo, settings: dict[str, Any]) -> DatasetMeta:
    opts = importer.opts
    if opts.fps and s.fps_recorded and abs(opts.fps - s.fps) > 1e-6:
        warnings.warn(f"--fps {opts.fps:g}: the source records {s.fps:g} fps; the store takes "
                      f"{opts.fps:g} (frames are not resampled)", stacklevel=2)  # fmt: skip
    a = s.action_dim
    info = {
        "import": settings,
        "source": s.info,
        "camera": s.camera,
        "cameras": s.cameras,
        "actions": {"relative_to": opts.relative_to, "names_raw": s.action_names} if a else {},
    }
    if a and opts.relative_to:
        if opts.relative_to not in s.state_dims:
            raise ValueError(
                f"{importer.src}: --relative-to {opts.relative_to!r}: no such state "
                f"(has {', '.join(s.state_dims) or 'none'})"
            )
        if s.state_dims[opts.relative_to] != a:
            raise ValueError(
                f"{importer.src}: --relative-to {opts.relative_to!r}: the state has "
                f"{s.state_dims[opts.relative_to]} dimensions, the action {a}"
            )
    if opts.noop is not None and len(opts.noop) != a:
        raise ValueError(f"--noop needs {a} values (the action dimension), got {len(opts.noop)}")
    names = list(s.action_names) or [f"a{k}" for k in range(a)]
    if opts.relative_to:
        names = [f"{n}-{opts.relative_to}" for n in names]
    return DatasetMeta(
        fps=float(opts.fps or s.fps),
        image_shape=(opts.resize, opts.resize, 3) if opts.resize else (1, 1, 3),
        action_dim=a,
        action_names=names if a else [],
        action_low=[-1.0] * a,
        action_high=[1.0] * a,
        complete=False,
        source=s.source,
        fields=[],
        info=info,
    )
