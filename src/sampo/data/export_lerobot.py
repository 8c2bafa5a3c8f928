"""Export an episode store as a LeRobotDataset v3.0 (``sampo export lerobot DIR --out DST``).

Written layout (LeRobot's v3.0 conventions, see :mod:`sampo.data.importers.lerobot`)::

    meta/info.json                                   codebase_version v3.0, fps, features, paths
    meta/stats.json                                  mean / std / min / max / count per feature
    meta/tasks.parquet                               task_index, indexed by task (the instruction)
    meta/episodes/chunk-000/file-000.parquet         one row per episode: lengths, tasks, offsets
    data/chunk-000/file-000.parquet                  one row per frame
    videos/observation.image/chunk-000/file-000.mp4  the frames, many episodes per file

A frame row holds ``observation.image`` (in the video), ``observation.state`` when the store has
states, ``action``, ``timestamp = frame_index / fps``, ``frame_index``, ``episode_index``,
``index``, ``task_index`` (and ``next.reward`` when the store has rewards). sampo's action a_t
moves o_t to o_{t+1}, so the last frame of an episode has none: its row repeats a_∅ (the last
action when a_∅ is absent), which the importer drops again, so export then import gives back
exactly the same actions, and the frames up to the video codec. Videos are AV1 (libsvtav1,
crf 30, GOP 2: LeRobot's defaults) unless ``vcodec``/``crf`` say otherwise; a file is closed
when it passes its size limit (LeRobot's 100 MB data, 200 MB video defaults). The export is
written into a temporary folder beside ``DST`` and renamed into place at the end. This module
writes the frames (data and video files); :mod:`sampo.data.export_lerobot_meta` the ``meta/``.
"""

from __future__ import annotations

import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.core.video_writer import VideoWriter, encoder_available
from sampo.data.export_lerobot_meta import (
    DATA_PATH,
    VIDEO_KEY,
    VIDEO_PATH,
    ImageStats,
    write_export_meta,
)
from sampo.data.store import EpisodeStore


@dataclass
class ExportOptions:
    vcodec: str = "libsvtav1"
    crf: int = 30
    gop: int = 2
    chunks_size: int = 1000
    data_file_mb: float = 100.0
    video_file_mb: float = 200.0
    robot_type: str | None = None

    def validate(self) -> None:
        """One-line errors naming the flag, before anything is written."""
        if not 0 <= self.crf <= 63:  # the range of libsvtav1 and libaom (libx264: 0..51)
            raise ValueError(f"--crf: must be in 0 .. 63, got {self.crf}")
        if self.gop < 1:
            raise ValueError(f"gop: must be >= 1, got {self.gop}")
        if self.chunks_size < 1 or self.data_file_mb <= 0 or self.video_file_mb <= 0:
            raise ValueError("chunks_size, data_file_mb and video_file_mb must be > 0")
        if not encoder_available(self.vcodec):
            raise ValueError(f"--vcodec {self.vcodec!r}: encoder not available in PyAV's FFmpeg")


def _fps(store: EpisodeStore) -> int:
    fps = float(store.meta.fps)
    if abs(fps - round(fps)) > 1e-6:
        raise ValueError(
            f"{store.root / 'meta.json'}: field 'fps' is {fps}; LeRobot needs an integer"
        )
    return int(round(fps))


def export_lerobot(
    src: str | Path, dst: str | Path, opts: ExportOptions | None = None, progress: bool = True
) -> dict[str, Any]:
    """Write the store ``src`` as a LeRobotDataset v3.0 at ``dst`` (which must not exist, or be
    an empty directory, and must not lie inside ``src``)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    opts = opts or ExportOptions()
    opts.validate()
    store = EpisodeStore.open(src)
    dst = Path(dst)
    empty_dir = dst.is_dir() and not any(dst.iterdir())
    if dst.exists() and not empty_dir:
        raise ValueError(f"{dst}: already exists; choose another --out or delete it")
    if dst.resolve().is_relative_to(Path(store.root).resolve()):
        raise ValueError(f"--out {dst}: lies inside the store {store.root}; choose another --out")
    m, fps = store.meta, _fps(store)
    H, W = int(m.image_shape[0]), int(m.image_shape[1])
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{dst.name}.", dir=dst.parent))
    try:
        ids = store.indices
        first = store.episode(ids[0])
        has_state = first.state is not None
        has_reward = first.rewards is not None
        tasks: list[str] = []
        ep_rows: list[dict] = []
        data_rows: list[pa.Table] = []
        data_bytes, d_file, v_file = 0, 0, 0
        video: VideoWriter | None = None
        acts_all, state_all, image = [], [], ImageStats()
        index = 0
        noop = None if m.noop_action is None else np.asarray(m.noop_action, np.float32)

        def flush_data():
            nonlocal data_rows, data_bytes, d_file
            if data_rows:
                path = tmp / DATA_PATH.format(
                    chunk_index=d_file // opts.chunks_size, file_index=d_file % opts.chunks_size
                )
                path.parent.mkdir(parents=True, exist_ok=True)
                pq.write_table(pa.concat_tables(data_rows), path)
                data_rows, data_bytes, d_file = [], 0, d_file + 1

        bar = tqdm(ids, desc="export lerobot", unit="ep", disable=not progress)
        for k, ep_id in enumerate(bar):  # LeRobot numbers episodes 0..N-1
            ep = store.episode(ep_id)
            T = len(ep)
            task = ep.instruction or ""
            if task not in tasks:
                tasks.append(task)
            cols: dict[str, pa.Array] = {}
            if m.action_dim:
                a = np.asarray(ep.actions, np.float32)
                last = noop if noop is not None else a[-1]
                a = np.concatenate([a, last[None]], 0)
                acts_all.append(a[:-1])
                cols["action"] = pa.array(list(a), pa.list_(pa.float32()))
            if has_state:
                s = np.asarray(ep.state, np.float32).reshape(T, -1)
                state_all.append(s)
                cols["observation.state"] = pa.array(list(s), pa.list_(pa.float32()))
            if has_reward:
                r = np.concatenate([np.asarray(ep.rewards, np.float32), [0.0]]).astype(np.float32)
                cols["next.reward"] = pa.array(r, pa.float32())
            fi = np.arange(T)
            cols["timestamp"] = pa.array((fi / fps).astype(np.float32), pa.float32())
            cols["frame_index"] = pa.array(fi, pa.int64())
            cols["episode_index"] = pa.array(np.full(T, k), pa.int64())
            cols["index"] = pa.array(index + fi, pa.int64())
            cols["task_index"] = pa.array(np.full(T, tasks.index(task)), pa.int64())
            table = pa.table(cols)
            frames = np.asarray(ep.frames)
            image.add(frames)
            if video is None:
                video = VideoWriter(
                    tmp
                    / VIDEO_PATH.format(
                        video_key=VIDEO_KEY,
                        chunk_index=v_file // opts.chunks_size,
                        file_index=v_file % opts.chunks_size,
                    ),
                    fps,
                    H,
                    W,
                    opts,
                )
            from_ts = video.frames / fps
            video.add(frames)
            ep_rows.append(
                {
                    "episode_index": k,
                    "tasks": [task],
                    "length": T,
                    "data/chunk_index": d_file // opts.chunks_size,
                    "data/file_index": d_file % opts.chunks_size,
                    "dataset_from_index": index,
                    "dataset_to_index": index + T,
                    f"videos/{VIDEO_KEY}/chunk_index": v_file // opts.chunks_size,
                    f"videos/{VIDEO_KEY}/file_index": v_file % opts.chunks_size,
                    f"videos/{VIDEO_KEY}/from_timestamp": from_ts,
                    f"videos/{VIDEO_KEY}/to_timestamp": video.frames / fps,
                    "meta/episodes/chunk_index": 0,
                    "meta/episodes/file_index": 0,
                }
            )
            index += T
            data_rows.append(table)
            data_bytes += table.nbytes
            if data_bytes > opts.data_file_mb * 2**20:
                flush_data()
            if video.bytes > opts.video_file_mb * 2**20:
                video.close()
                v_file, video = v_file + 1, None
        flush_data()
        if video is not None:
            video.close()
        write_export_meta(
            tmp, m, opts, fps, ep_rows, tasks, index, image, state_all, acts_all, has_reward
        )
        if empty_dir:
            dst.rmdir()
        os.rename(tmp, dst)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {
        "path": str(dst),
        "episodes": len(ids),
        "frames": index,
        "video_codec": opts.vcodec,
        "tasks": len(tasks),
    }
