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
written into a temporary folder beside ``DST`` and renamed into place at the end.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.core.io import atomic_write_json
from sampo.core.video_writer import VideoWriter, encoder_available
from sampo.data.store import EpisodeStore

VIDEO_KEY = "observation.image"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CODEC_NAMES = {"libsvtav1": "av1", "libaom-av1": "av1", "libx264": "h264", "mpeg4": "mpeg4"}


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


def _stats(x: np.ndarray) -> dict[str, Any]:
    return {
        "mean": x.mean(0).tolist(),
        "std": x.std(0).tolist(),
        "min": x.min(0).tolist(),
        "max": x.max(0).tolist(),
        "count": [int(len(x))],
    }


def _tasks_table(tasks: list[str]):
    """meta/tasks.parquet as pandas writes it: column task_index, index "task"."""
    import pyarrow as pa

    table = pa.table(
        {
            "task_index": pa.array(range(len(tasks)), pa.int64()),
            "task": pa.array(tasks, pa.string()),
        }
    )
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": "task",
                "field_name": "task",
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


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
        acts_all, state_all, img_sum = [], [], np.zeros((3, 3))  # sum, sum of squares, count
        img_min, img_max = np.full(3, 255.0), np.zeros(3)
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
            f = frames.reshape(-1, 3).astype(np.float64) / 255.0
            img_sum += np.stack([f.sum(0), (f**2).sum(0), np.full(3, len(f))])
            img_min, img_max = (
                np.minimum(img_min, f.min(0) * 255),
                np.maximum(img_max, f.max(0) * 255),
            )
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
        ep_path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_path.parent.mkdir(parents=True, exist_ok=True)
        pq.write_table(pa.Table.from_pylist(ep_rows), ep_path)
        pq.write_table(_tasks_table(tasks), tmp / "meta" / "tasks.parquet")
        mean = img_sum[0] / img_sum[2]
        stats = {
            VIDEO_KEY: {
                "mean": [[[float(x)]] for x in mean],
                "std": [
                    [[float(x)]] for x in np.sqrt(np.maximum(img_sum[1] / img_sum[2] - mean**2, 0))
                ],
                "min": [[[float(x) / 255]] for x in img_min],
                "max": [[[float(x) / 255]] for x in img_max],
                "count": [int(img_sum[2][0])],
            }
        }
        features: dict[str, Any] = {
            VIDEO_KEY: {
                "dtype": "video",
                "shape": [H, W, 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": H,
                    "video.width": W,
                    "video.codec": CODEC_NAMES.get(opts.vcodec, opts.vcodec),
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": False,
                    "video.fps": fps,
                    "video.channels": 3,
                    "has_audio": False,
                },
            },
        }
        if has_state:
            features["observation.state"] = {
                "dtype": "float32",
                "shape": [int(state_all[0].shape[1])],
                "names": None,
                "fps": fps,
            }
            stats["observation.state"] = _stats(np.concatenate(state_all))
        if m.action_dim:
            features["action"] = {
                "dtype": "float32",
                "shape": [m.action_dim],
                "names": list(m.action_names) or None,
                "fps": fps,
            }
            stats["action"] = _stats(np.concatenate(acts_all))
        if has_reward:
            features["next.reward"] = {"dtype": "float32", "shape": [1], "names": None, "fps": fps}
        for key, dtype in (
            ("timestamp", "float32"),
            ("frame_index", "int64"),
            ("episode_index", "int64"),
            ("index", "int64"),
            ("task_index", "int64"),
        ):
            features[key] = {"dtype": dtype, "shape": [1], "names": None, "fps": fps}
        info = {
            "codebase_version": "v3.0",
            "robot_type": opts.robot_type,
            "total_episodes": len(ids),
            "total_frames": index,
            "total_tasks": len(tasks),
            "chunks_size": opts.chunks_size,
            "data_files_size_in_mb": opts.data_file_mb,
            "video_files_size_in_mb": opts.video_file_mb,
            "fps": fps,
            "splits": {"train": f"0:{len(ids)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
        }
        # a_∅ (null when absent), its provenance and the action bounds the model normalises
        # with (the declared ones, not the observed range), read back by `sampo import`
        noop = None if m.noop_action is None else list(m.noop_action)
        bounds = {"action_low": list(m.action_low), "action_high": list(m.action_high)}
        info["sampo"] = {"noop_action": noop, "noop_source": m.noop_source, **bounds}
        atomic_write_json(tmp / "meta" / "info.json", info)
        atomic_write_json(tmp / "meta" / "stats.json", stats)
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
