"""The ``meta/`` side of a LeRobotDataset v3.0 export (:mod:`sampo.data.export_lerobot`).

Holds the export's file layout (the path templates of LeRobot's v3.0 conventions), the running
per-channel statistics of the frames (:class:`ImageStats`, in [0, 1] as LeRobot stores them) and
what goes into ``meta/``: ``episodes/chunk-000/file-000.parquet`` (one row per episode),
``tasks.parquet`` (task_index, indexed by task, as pandas writes it), ``info.json`` (codebase
version, sizes, paths, the feature schema, and under ``sampo`` the a_∅ and action bounds that
``sampo import`` reads back) and ``stats.json`` (mean / std / min / max / count per feature).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sampo.core.io import atomic_write_json
from sampo.data.meta import DatasetMeta

if TYPE_CHECKING:
    from sampo.data.export_lerobot import ExportOptions

VIDEO_KEY = "observation.image"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CODEC_NAMES = {"libsvtav1": "av1", "libaom-av1": "av1", "libx264": "h264", "mpeg4": "mpeg4"}


class ImageStats:
    """Per-channel mean / std / min / max / count of uint8 RGB frames, gathered episode by
    episode (in [0, 1], the scale LeRobot's stats use for images)."""

    def __init__(self) -> None:
        self.sums = np.zeros((3, 3))  # sum, sum of squares, count
        self.min, self.max = np.full(3, 255.0), np.zeros(3)

    def add(self, frames: np.ndarray) -> None:
        f = frames.reshape(-1, 3).astype(np.float64) / 255.0
        self.sums += np.stack([f.sum(0), (f**2).sum(0), np.full(3, len(f))])
        self.min, self.max = (
            np.minimum(self.min, f.min(0) * 255),
            np.maximum(self.max, f.max(0) * 255),
        )

    def stats(self) -> dict[str, Any]:
        s = self.sums
        mean = s[0] / s[2]
        return {
            "mean": [[[float(x)]] for x in mean],
            "std": [[[float(x)]] for x in np.sqrt(np.maximum(s[1] / s[2] - mean**2, 0))],
            "min": [[[float(x) / 255]] for x in self.min],
            "max": [[[float(x) / 255]] for x in self.max],
            "count": [int(s[2][0])],
        }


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


def write_export_meta(
    root: Path,
    m: DatasetMeta,
    opts: ExportOptions,
    fps: int,
    episodes: list[dict],
    tasks: list[str],
    frames: int,
    image: ImageStats,
    states: list[np.ndarray],
    actions: list[np.ndarray],
    has_reward: bool,
) -> None:
    """Write ``meta/`` under ``root``: the ``episodes`` rows, the ``tasks``, and ``info.json``
    and ``stats.json`` for ``frames`` frames whose states (empty: the store has none) and
    actions (without the last frame's repeat) were gathered in ``states`` and ``actions``."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    ep_path = root / EPISODES_PATH.format(chunk_index=0, file_index=0)
    ep_path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.Table.from_pylist(episodes), ep_path)
    pq.write_table(_tasks_table(tasks), root / "meta" / "tasks.parquet")
    H, W = int(m.image_shape[0]), int(m.image_shape[1])
    stats = {VIDEO_KEY: image.stats()}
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
    source = (m.info or {}).get("source") or {}  # what an import recorded of its source
    if states:
        main = (m.info or {}).get("import", {}).get("relative_to")
        names = source.get("state_names") or {}
        names = names.get(main) if main in names else next(iter(names.values()), None)
        dim = int(states[0].shape[1])
        features["observation.state"] = {
            "dtype": "float32",
            "shape": [dim],
            "names": names if isinstance(names, list) and len(names) == dim else None,
            "fps": fps,
        }
        stats["observation.state"] = _stats(np.concatenate(states))
    if m.action_dim:
        features["action"] = {
            "dtype": "float32",
            "shape": [m.action_dim],
            "names": list(m.action_names) or None,
            "fps": fps,
        }
        stats["action"] = _stats(np.concatenate(actions))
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
        "robot_type": opts.robot_type or source.get("robot_type"),
        "total_episodes": len(episodes),
        "total_frames": frames,
        "total_tasks": len(tasks),
        "chunks_size": opts.chunks_size,
        "data_files_size_in_mb": opts.data_file_mb,
        "video_files_size_in_mb": opts.video_file_mb,
        "fps": fps,
        "splits": {"train": f"0:{len(episodes)}"},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH,
        "features": features,
    }
    # a_∅ (null when absent), its provenance and the action bounds the model normalises
    # with (the declared ones, not the observed range), read back by `sampo import`
    noop = None if m.noop_action is None else list(m.noop_action)
    bounds = {"action_low": list(m.action_low), "action_high": list(m.action_high)}
    info["sampo"] = {"noop_action": noop, "noop_source": m.noop_source, **bounds}
    atomic_write_json(root / "meta" / "info.json", info)
    atomic_write_json(root / "meta" / "stats.json", stats)
