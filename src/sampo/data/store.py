"""The on-disk episode store every part of sampo reads.

Layout of a dataset directory::

    DIR/meta.json                       DatasetMeta (format, fps, actions, a_∅, splits, episodes)
    DIR/episodes/000042/episode.json    length, arrays present, sha256 of each, instruction
    DIR/episodes/000042/frames.npy      (T, H, W, 3) uint8
    DIR/episodes/000042/actions.npy     (T-1, A) float32; a_t moves o_t to o_{t+1}
    DIR/episodes/000042/<name>.npy      optional: rewards (T-1,), success (T-1,), state (T, P),
                                        actions_raw (T-1, A'), and extras

Arrays are plain ``.npy`` files opened memory-mapped, so a dataset is never loaded whole. An
episode is written into a temporary folder and renamed into place (atomic); ``meta.json`` is
rewritten atomically and carries ``complete: false`` while a dataset is being built, so an
interrupted build is detected (and resumed by the command that builds it).
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import tempfile
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sampo.core.io import atomic_write_json, file_sha256, read_json
from sampo.core.lock import dir_entries
from sampo.data.episode_format import (
    ARRAY_DTYPES,
    EPISODE_ARRAYS,
    CorruptEpisodeError,
    expected_shape,
    fits,
    read_episode_json,
)
from sampo.data.meta import DatasetMeta, EpisodeRecord


@dataclass
class Episode:
    """One episode, arrays memory-mapped read-only."""

    index: int
    frames: np.ndarray  # (T, H, W, 3) uint8
    actions: np.ndarray | None = None  # (T-1, A) float32
    rewards: np.ndarray | None = None  # (T-1,)
    success: np.ndarray | None = None  # (T-1,) bool
    state: np.ndarray | None = None  # (T, P)
    actions_raw: np.ndarray | None = None
    instruction: str | None = None
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    def __len__(self) -> int:
        return int(self.frames.shape[0])


# arrays a store keeps finite (the actions too, checked on every read): what the heads learn from
FINITE = ("state", "rewards", "actions_raw")


def first_bad_row(arr: np.ndarray) -> int:
    """The first row of ``arr`` holding NaN or inf."""
    return int(np.argwhere(~np.isfinite(np.asarray(arr, dtype=np.float64)))[0][0])


def episode_name(index: int) -> str:
    return f"{index:06d}"


def write_episode(
    root: str | Path,
    index: int,
    frames: np.ndarray,
    actions: np.ndarray | None = None,
    instruction: str | None = None,
    **arrays: np.ndarray | None,
) -> EpisodeRecord:
    """Write one episode atomically (temp folder, then rename) and return its record.

    ``frames`` is (T, H, W, 3) uint8; ``actions`` (T-1, A) or (T, A) float32 (a trailing action
    after the last frame is dropped). Other keyword arrays are stored as ``<name>.npy``.
    """
    root = Path(root)
    frames = np.asarray(frames)
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8:
        raise ValueError(
            f"episode {index}: frames must be (T, H, W, 3) uint8, got {frames.shape} {frames.dtype}"
        )
    T = frames.shape[0]
    payload: dict[str, np.ndarray] = {"frames": frames}
    if actions is not None:
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or actions.shape[0] not in (T - 1, T):
            raise ValueError(
                f"episode {index}: actions must be (T-1, A) with T={T}, got {actions.shape}"
            )
        if not np.isfinite(actions).all():
            raise ValueError(f"episode {index}: actions contain NaN or inf")
        payload["actions"] = actions[: T - 1]
    for name, arr in arrays.items():
        if arr is not None:
            payload[name] = np.asarray(arr)
            if name in FINITE and not np.isfinite(payload[name]).all():
                raise ValueError(f"episode {index}: {name!r} holds NaN or inf (row "
                                 f"{first_bad_row(payload[name])})")  # fmt: skip
    ep_dir = root / "episodes"
    ep_dir.mkdir(parents=True, exist_ok=True)
    final = ep_dir / episode_name(index)
    tmp = Path(tempfile.mkdtemp(prefix=f".tmp-{episode_name(index)}-", dir=ep_dir))
    try:
        files = {}
        for name, arr in payload.items():
            path = tmp / f"{name}.npy"
            np.save(path, np.ascontiguousarray(arr), allow_pickle=False)
            files[name] = {
                "sha256": file_sha256(path),
                "shape": list(arr.shape),
                "dtype": str(arr.dtype),
            }
        info = {"index": index, "length": T, "instruction": instruction, "arrays": files}
        (tmp / "episode.json").write_text(json.dumps(info, indent=1, sort_keys=True))
        if final.exists():
            shutil.rmtree(final)
        os.rename(tmp, final)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return EpisodeRecord(index=index, length=T, name=final.name)


def clean_partial_episodes(root: str | Path) -> int:
    """Remove temporary folders left by an interrupted writer; returns how many."""
    ep_dir = Path(root) / "episodes"
    stale = list(ep_dir.glob(".tmp-*")) if ep_dir.exists() else []
    for d in stale:
        shutil.rmtree(d, ignore_errors=True)
    return len(stale)


def write_meta(root: str | Path, meta: DatasetMeta) -> None:
    meta.validate(str(Path(root) / "meta.json"))
    atomic_write_json(Path(root) / "meta.json", meta.to_json())


def read_meta(root: str | Path) -> DatasetMeta:
    path = Path(root) / "meta.json"
    if Path(root).exists() and not Path(root).is_dir():
        raise NotADirectoryError(f"{root}: is a file, not a dataset directory")
    if not Path(root).is_dir():
        raise FileNotFoundError(f"{root}: dataset directory not found")
    return DatasetMeta.from_json(read_json(path, "dataset metadata"), where=path)


def existing_store_complete(
    out: Path, key: str, settings: dict, other: str, hint: str = ""
) -> bool:
    """Whether the store a writer resumes at ``out`` is already complete: the writer's
    ``settings`` must equal those recorded under ``meta.info[key]`` (else ``other`` names what is
    there in the error, ``hint`` ends it), and a folder that is not a store must be empty (a new
    or partly written store, False)."""
    if (out / "meta.json").exists():
        old = read_meta(out)
        if old.info.get(key) != settings:
            raise ValueError(
                f"{out / 'meta.json'}: {other} is already there "
                f"(choose another --out, or delete it){hint}"
            )
        return old.complete
    if dir_entries(out):
        raise ValueError(
            f"{out}: directory exists and is not an episode store; choose another --out"
        )
    return False


class EpisodeStore:
    """Read access to a dataset directory. Use :meth:`open`."""

    def __init__(self, root: Path, meta: DatasetMeta, bad: dict[int, str]):
        self.root = root
        self.meta = meta
        self.skipped = bad  # episode index -> reason, for episodes skipped with skip_bad=True
        self._by_index = {e.index: e for e in meta.episodes if e.index not in bad}

    @classmethod
    def open(
        cls,
        root: str | Path,
        skip_bad: bool = False,
        allow_incomplete: bool = False,
        verify: bool = False,
    ) -> EpisodeStore:
        """Open a dataset; every episode's files are checked (shapes, dtypes, sizes; hashes if
        ``verify``). A bad episode raises :class:`CorruptEpisodeError` naming the file, unless
        ``skip_bad``, which drops it and records why in ``store.skipped``."""
        root = Path(root)
        meta = read_meta(root)
        if not meta.complete and not allow_incomplete:
            raise ValueError(
                f"{root / 'meta.json'}: dataset is incomplete "
                f"({meta.num_episodes} episodes indexed); "
                "rerun the command that built it (collect / import) to resume it (where that "
                "command fails on its source, fix the source or delete this directory)"
            )
        store = cls(root, meta, {})
        bad: dict[int, str] = {}
        for rec in meta.episodes:
            try:
                store._load(rec, verify=verify)
            except CorruptEpisodeError as exc:
                if not skip_bad:
                    raise
                bad[rec.index] = str(exc)
        if bad and len(bad) == len(meta.episodes):
            first = bad[min(bad)]
            raise CorruptEpisodeError(f"{root}: all {len(bad)} episode(s) are bad (first: {first})")
        if bad:
            first = min(bad)
            warnings.warn(
                f"{root}: skipped {len(bad)} bad episode(s) {sorted(bad)} "
                f"(episode {first}: {bad[first]})",
                stacklevel=2,
            )
        return cls(root, meta, bad)

    def __len__(self) -> int:
        return len(self._by_index)

    @property
    def indices(self) -> list[int]:
        return sorted(self._by_index)

    def episode_ids(self, split: str | None = None) -> list[int]:
        """Episode indices of a split ("train", "val", "test"), or all when ``split`` is None."""
        if split is None:
            return self.indices
        if split not in self.meta.splits:
            raise ValueError(f"{self.root}: no split {split!r} (has {sorted(self.meta.splits)})")
        return [i for i in self.meta.splits[split] if i in self._by_index]

    def episode(self, index: int) -> Episode:
        if index not in self._by_index:
            raise KeyError(f"{self.root}: no episode {index}")
        return self._load(self._by_index[index])

    def fingerprint(self) -> str:
        """A digest that changes whenever any stored array or the metadata changes."""
        h = hashlib.sha256((self.root / "meta.json").read_bytes())
        for rec in self.meta.episodes:
            if rec.index in self._by_index:
                h.update((self.root / "episodes" / rec.name / "episode.json").read_bytes())
        return h.hexdigest()[:32]

    def _load(self, rec: EpisodeRecord, verify: bool = False) -> Episode:
        folder = self.root / "episodes" / rec.name
        info_path = folder / "episode.json"
        info = read_episode_json(info_path, rec)
        T = rec.length
        wanted = ["frames", "actions"] if self.meta.action_dim else ["frames"]
        absent = [n for n in wanted if n not in info["arrays"]]
        if absent:
            raise CorruptEpisodeError(f"{info_path}: field 'arrays' has no {absent}")
        arrays: dict[str, np.ndarray] = {}
        for name, desc in info["arrays"].items():
            path = folder / f"{name}.npy"
            if not path.is_file():
                raise CorruptEpisodeError(f"{path}: missing (listed in {info_path.name})")
            try:
                arr = np.load(path, mmap_mode="r", allow_pickle=False)
            except Exception as exc:  # any file numpy cannot parse (a flipped header byte can
                # even give a SyntaxError from the header's literal) is a corrupt file
                why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
                raise CorruptEpisodeError(f"{path}: unreadable or truncated ({why})") from None
            if list(arr.shape) != desc["shape"] or str(arr.dtype) != desc["dtype"]:
                raise CorruptEpisodeError(
                    f"{path}: shape/dtype {arr.shape} {arr.dtype} differ from episode.json "
                    f"({desc['shape']} {desc['dtype']})"
                )
            if verify and file_sha256(path) != desc["sha256"]:
                raise CorruptEpisodeError(f"{path}: sha256 differs from episode.json (corrupted)")
            want = expected_shape(name, T, self.meta)
            if want is not None and not fits(arr.shape, want):
                shown = ", ".join("*" if d is None else str(d) for d in want)
                raise CorruptEpisodeError(f"{path}: shape {arr.shape}, expected ({shown})")
            dtype = ARRAY_DTYPES.get(name)
            if dtype is not None and arr.dtype != dtype:
                raise CorruptEpisodeError(f"{path}: dtype {arr.dtype}, the format says {dtype}")
            if name == "actions" and not np.isfinite(arr).all():  # refused at write, too
                raise CorruptEpisodeError(f"{path}: holds NaN or inf")
            if verify and name in FINITE and not np.isfinite(arr).all():
                raise CorruptEpisodeError(f"{path}: holds NaN or inf (row {first_bad_row(arr)})")
            arrays[name] = arr
        frames = arrays.pop("frames")
        known = {k: arrays.pop(k) for k in EPISODE_ARRAYS[1:] if k in arrays}
        return Episode(
            index=rec.index,
            frames=frames,
            instruction=info.get("instruction"),
            extras=arrays,
            **known,
        )
