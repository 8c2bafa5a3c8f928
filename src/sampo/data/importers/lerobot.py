"""LeRobotDataset v2.1 (also v2.0) and v3.0, read with pyarrow (tables) and PyAV (videos).

Common to both: ``meta/info.json`` holds ``codebase_version``, ``fps``, ``features`` (name ->
dtype, shape, names; cameras have dtype ``video`` or ``image``), the ``data_path`` and
``video_path`` templates and ``splits`` (``{"train": "0:N"}``). A data row is one frame:
``timestamp`` (seconds from the episode start), ``frame_index``, ``episode_index``, ``index``,
``task_index``, ``action``, ``observation.state`` and the other features.

- v2.1: one parquet and one mp4 per camera per episode (``data/chunk-{episode_chunk:03d}/
  episode_{episode_index:06d}.parquet``, ``videos/chunk-{episode_chunk:03d}/{video_key}/
  episode_{episode_index:06d}.mp4``, chunk = episode // chunks_size); episodes and their tasks
  in ``meta/episodes.jsonl``.
- v3.0: many episodes per file (``data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet``,
  ``videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4``); per episode, the
  rows of ``meta/episodes/chunk-*/file-*.parquet`` give ``data/chunk_index``, ``data/file_index``,
  ``dataset_from_index``, ``dataset_to_index``, ``tasks``, ``length`` and, per camera,
  ``videos/{key}/chunk_index``, ``file_index``, ``from_timestamp``, ``to_timestamp``; a frame is at
  ``from_timestamp + timestamp`` in its video file. Videos are AV1 by default (any codec PyAV
  decodes is read).

Frames are matched to rows by timestamp (within ``--tolerance`` seconds, default 1 ms). The
camera is ``--camera KEY`` (full key or the part after ``observation.images.``), the action
``--action-key`` (default ``action``); ``observation.*`` vectors are states (LeRobot's PushT:
``--relative-to observation.state`` stores target - position, the no-op then being 0).
"""

from __future__ import annotations

import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from sampo.core.io import read_json
from sampo.data.importers.base import EpisodeRef, Importer, SourceEpisode, SourceInfo
from sampo.data.importers.media import decode_image, frames_at
from sampo.data.meta import NOOP_SOURCES, is_number


def column_array(table, name: str, where: str) -> np.ndarray:
    """A parquet column as numpy: (n,) for scalars, (n, k) for fixed-length lists."""
    import pyarrow as pa

    if name not in table.column_names:
        raise ValueError(f"{where}: missing column {name!r}")
    col = table.column(name).combine_chunks()
    if (
        pa.types.is_list(col.type)
        or pa.types.is_fixed_size_list(col.type)
        or pa.types.is_large_list(col.type)
    ):
        n = len(col)
        if col.null_count:
            raise ValueError(f"{where}: column {name!r} has null rows")
        flat = col.flatten().to_numpy(zero_copy_only=False)
        if n and flat.size % n:
            raise ValueError(f"{where}: column {name!r} has rows of different lengths")
        return flat.reshape(n, -1) if n else flat.reshape(0, 0)
    return col.to_numpy(zero_copy_only=False)


def _jsonl(path: Path) -> list[dict]:
    import json

    if not path.exists():
        raise FileNotFoundError(f"{path}: LeRobot episodes file not found")
    out = []
    for k, line in enumerate(path.read_text().splitlines()):
        if line.strip():
            try:
                out.append(json.loads(line))
            except json.JSONDecodeError as exc:
                raise ValueError(f"{path}: line {k + 1} is not JSON ({exc})") from None
    return out


class LeRobotImporter(Importer):
    name = "lerobot"

    def __init__(self, src, opts):
        super().__init__(src, opts)
        self.info_path = self.src / "meta" / "info.json"
        self.meta = read_json(self.info_path, "LeRobot meta/info.json")
        self.version = str(self.meta.get("codebase_version", ""))
        if not self.version.startswith(("v2", "v3")):
            raise ValueError(
                f"{self.info_path}: field 'codebase_version' is {self.version!r}; "
                "v2.0, v2.1 and v3.0 are supported"
            )
        for key in ("fps", "features", "data_path"):
            if key not in self.meta:
                raise ValueError(f"{self.info_path}: missing field {key!r}")
        fps = self.meta["fps"]
        if isinstance(fps, bool) or not isinstance(fps, (int, float)) or not 0 < fps < float("inf"):
            raise ValueError(
                f"{self.info_path}: field 'fps': must be a positive number, got {fps!r}"
            )
        self.features: dict = self.meta["features"]
        self._table_cache: tuple[Path, object] | None = None
        self._rate_warned = False  # _check_rate warns once per import

    # ------------------------------------------------------------------ schema
    def info(self) -> SourceInfo:
        cams = [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]
        short = {k.removeprefix("observation.images."): k for k in cams}
        cam = self.opts.camera
        cam = short.get(cam, cam) if cam else (cams[0] if cams else None)
        self.camera = self.pick_camera(cams, cam or "", str(self.info_path), requested=cam)
        akey = self.opts.action_key or "action"
        if akey not in self.features:
            if self.opts.action_key:
                raise ValueError(f"{self.info_path}: field 'features' has no {akey!r}")
            self.action_key, adim, names = None, 0, []
        else:
            self.action_key = akey
            adim = int(np.prod(self.features[akey].get("shape", [1])))
            names = self._names(akey) or []
        self.state_keys = [
            k
            for k, f in self.features.items()
            if k.startswith("observation.")
            and f.get("dtype", "").startswith("float")
            and len(f.get("shape", [])) == 1
        ]
        noop, noop_source = self._recorded_noop(adim)
        return SourceInfo(
            noop=noop,
            noop_source=noop_source,
            action_bounds=self._recorded_bounds(adim),
            source=f"LeRobotDataset {self.version} ({self.meta.get('robot_type') or 'robot'})",
            fps=float(self.meta["fps"]),
            fps_recorded=True,
            action_dim=adim,
            action_names=names,
            state_dims={k: int(self.features[k]["shape"][0]) for k in self.state_keys},
            cameras=cams,
            camera=self.camera,
            info={
                "codebase_version": self.version,
                "robot_type": self.meta.get("robot_type"),
                "action_key": self.action_key,
                "state_names": {k: self._names(k) for k in self.state_keys},
            },
        )

    def _names(self, key: str) -> list[str] | None:
        """The per-dimension names ``info.json`` gives feature ``key`` (None without them)."""
        f = self.features[key]
        names = f.get("names")
        if isinstance(names, dict):  # {"motors": [...]} in some datasets
            names = next(iter(names.values()), None)
        dim = int(np.prod(f.get("shape", [1])))
        return [str(n) for n in names] if isinstance(names, list) and len(names) == dim else None

    def _recorded_noop(self, adim: int) -> tuple[list[float] | None, str | None]:
        """a_∅ and its provenance as ``sampo export lerobot`` records them (info.json ``sampo``;
        ``(None, "absent")`` for a store without one), for the default action key only."""
        rec = self.meta.get("sampo")
        if self.action_key != "action" or not isinstance(rec, dict) or "noop_action" not in rec:
            return None, None
        noop, source = rec["noop_action"], rec.get("noop_source")
        where = f"{self.info_path}: field 'sampo."
        if source not in NOOP_SOURCES or (noop is None) != (source == "absent"):
            raise ValueError(f"{where}noop_source': {source!r} does not fit noop_action {noop!r}")
        if noop is not None and not (len(noop) == adim and all(map(is_number, noop))):
            raise ValueError(f"{where}noop_action': needs {adim} finite numbers, got {noop!r}")
        return (None if noop is None else [float(x) for x in noop]), source

    def _recorded_bounds(self, adim: int) -> tuple[list[float], list[float]] | None:
        """The action bounds ``sampo export lerobot`` records (info.json ``sampo``), or None."""
        rec = self.meta.get("sampo")
        if self.action_key != "action" or not isinstance(rec, dict) or "action_low" not in rec:
            return None
        lo, hi = rec["action_low"], rec.get("action_high")
        ok = [isinstance(b, list) and len(b) == adim and all(map(is_number, b)) for b in (lo, hi)]
        if not all(ok) or any(a >= b for a, b in zip(lo, hi)):
            raise ValueError(
                f"{self.info_path}: field 'sampo.action_low' / 'action_high': needs {adim} "
                f"finite numbers each, low < high, got {lo!r} / {hi!r}"
            )
        return [float(x) for x in lo], [float(x) for x in hi]

    def _split_of(self) -> dict[int, str]:
        out = {}
        for name, rng in (self.meta.get("splits") or {}).items():
            try:
                a, b = (int(x) for x in str(rng).split(":"))
            except ValueError:
                continue
            for i in range(a, b):
                out[i] = name
        return out if len(set(out.values())) > 1 else {}

    # ------------------------------------------------------------------ episodes
    def refs(self) -> Iterator[EpisodeRef]:
        if not hasattr(self, "camera"):
            self.info()
        splits = self._split_of()
        rows = self._episode_rows()
        for row in rows:
            ep = int(row["episode_index"])
            yield EpisodeRef(
                key=f"episode_{ep:06d}",
                where=f"{self.src} (episode {ep})",
                split=splits.get(ep),
                payload=row,
            )

    def _episode_rows(self) -> list[dict]:
        if self.version.startswith("v2"):
            return _jsonl(self.src / "meta" / "episodes.jsonl")
        import pyarrow.parquet as pq

        files = sorted((self.src / "meta" / "episodes").glob("chunk-*/file-*.parquet"))
        if not files:
            raise FileNotFoundError(f"{self.src / 'meta' / 'episodes'}: no chunk-*/file-*.parquet")
        rows = []
        for f in files:
            try:
                t = pq.read_table(f, columns=None)
            except Exception as exc:  # pyarrow raises several types for a corrupt file
                raise ValueError(f"{f}: not a readable parquet file ({exc})") from None
            cols = [c for c in t.column_names if not c.startswith("stats/")]
            for need in ("episode_index", "length", "data/chunk_index", "data/file_index"):
                if need not in cols:
                    raise ValueError(f"{f}: missing column {need!r}")
            rows += t.select(cols).to_pylist()
        return sorted(rows, key=lambda r: r["episode_index"])

    def _table(self, path: Path, where: str):
        import pyarrow.parquet as pq

        if self._table_cache and self._table_cache[0] == path:
            return self._table_cache[1]
        if not path.exists():
            raise FileNotFoundError(f"{path}: data file not found ({where})")
        try:
            table = pq.read_table(path)
        except Exception as exc:
            raise ValueError(f"{path}: not a readable parquet file ({exc})") from None
        self._table_cache = (path, table)
        return table

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        row = ref.payload
        ep = int(row["episode_index"])
        if self.version.startswith("v2"):
            chunk = ep // int(self.meta.get("chunks_size", 1000))
            path = self.src / self.meta["data_path"].format(episode_chunk=chunk, episode_index=ep)
            table = self._table(path, ref.where)
        else:
            path = self.src / self.meta["data_path"].format(
                chunk_index=int(row["data/chunk_index"]), file_index=int(row["data/file_index"])
            )
            table = self._table(path, ref.where)
            idx = column_array(table, "episode_index", str(path))
            table = table.filter(idx == ep)
        where = f"{path} (episode {ep})"
        n = table.num_rows
        if n != int(row.get("length", n)):
            raise ValueError(
                f"{where}: {n} rows, the episodes metadata says length {row['length']}"
            )
        if n < 2:
            raise ValueError(f"{where}: {n} row(s)")
        ts = column_array(table, "timestamp", where).astype(np.float64).reshape(n)
        self._check_rate(ts, where)
        frames = self._frames(table, row, ep, ts, where)
        actions = None
        if self.action_key:
            actions = column_array(table, self.action_key, where).astype(np.float32).reshape(n, -1)
        states = {
            k: column_array(table, k, where).astype(np.float32).reshape(n, -1)
            for k in self.state_keys
            if k in table.column_names
        }
        rewards = None
        if "next.reward" in table.column_names:
            rewards = column_array(table, "next.reward", where).astype(np.float32).reshape(n)
        tasks = row.get("tasks") or []
        return SourceEpisode(
            frames=frames,
            actions=actions,
            states=states,
            instruction=str(tasks[0]) if tasks else None,
            rewards=rewards,
        )

    def _check_rate(self, ts: np.ndarray, where: str) -> None:
        """Warn (once per import) where the rows' timestamps step at another rate than
        ``info.json``'s ``fps`` (more than 10 % apart): the store keeps every row as one step and
        records ``fps``, which then mislabels the data's time step."""
        if self.opts.fps or self._rate_warned or len(ts) < 2:
            return
        step = float(np.median(np.diff(ts)))
        if step <= 0:
            return
        rate, fps = 1.0 / step, float(self.meta["fps"])
        if abs(rate - fps) > 0.1 * fps:
            self._rate_warned = True
            warnings.warn(
                f"{self.info_path}: field 'fps' is {fps:g}, but the timestamps of {where} step "
                f"at {rate:.3g} per second; the store records {fps:g} (pass --fps to set the "
                "rate; frames are not resampled)",
                stacklevel=2,
            )

    def _frames(self, table, row: dict, ep: int, ts: np.ndarray, where: str) -> np.ndarray:
        key = self.camera
        if self.features[key]["dtype"] == "image":
            if key not in table.column_names:
                raise ValueError(f"{where}: missing column {key!r}")
            col = table.column(key).to_pylist()
            out = []
            for t, cell in enumerate(col):
                data = cell.get("bytes") if isinstance(cell, dict) else None
                if not data:
                    raise ValueError(f"{where}: column {key!r} row {t} holds no image bytes")
                out.append(self.resize(decode_image(data, f"{where}: {key}[{t}]", self.min_side)))
            return np.stack(out)
        if self.version.startswith("v2"):
            chunk = ep // int(self.meta.get("chunks_size", 1000))
            video = self.src / self.meta["video_path"].format(
                episode_chunk=chunk, video_key=key, episode_index=ep
            )
            offset = 0.0
        else:
            for f in ("chunk_index", "file_index", "from_timestamp"):
                if f"videos/{key}/{f}" not in row:
                    raise ValueError(f"{self.src}/meta/episodes: missing column 'videos/{key}/{f}'")
            video = self.src / self.meta["video_path"].format(
                video_key=key,
                chunk_index=int(row[f"videos/{key}/chunk_index"]),
                file_index=int(row[f"videos/{key}/file_index"]),
            )
            offset = float(row[f"videos/{key}/from_timestamp"])
        if not video.exists():
            raise FileNotFoundError(f"{video}: video file not found (episode {ep})")
        return frames_at(
            video, ts + offset, f"{video} (episode {ep})", self.opts.tolerance, self.opts.resize
        )
