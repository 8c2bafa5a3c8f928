"""What the files of one stored episode must hold (see :mod:`sampo.data.store` for the layout).

``episode.json``: ``index`` and ``length`` (as in ``meta.json``), ``instruction`` (a string or
null) and ``arrays``, one entry per ``<name>.npy`` with its ``shape``, ``dtype`` and ``sha256``.
The arrays the format names have fixed shapes and dtypes for an episode of T frames: frames
(T, H, W, 3) uint8, actions (T-1, A) float32, rewards and success (T-1,), state (T, P),
actions_raw (T-1, A'); other arrays (extras) may be anything. A file that breaks any of this is a
:class:`CorruptEpisodeError` naming the file and the field.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from sampo.data.meta import DatasetMeta, EpisodeRecord

EPISODE_ARRAYS = ("frames", "actions", "rewards", "success", "state", "actions_raw")


class CorruptEpisodeError(ValueError):
    """An episode file is missing, truncated or inconsistent; the message names the file."""


# The dtype the format declares for an array (the others may have any dtype).
ARRAY_DTYPES = {"frames": np.dtype(np.uint8), "actions": np.dtype(np.float32)}


def expected_shape(name: str, T: int, meta: DatasetMeta) -> tuple[int | None, ...] | None:
    """The shape the format gives an array of an episode of T frames (None: any size)."""
    if name == "frames":
        return (T, *meta.image_shape)
    if name == "actions":
        return (T - 1, meta.action_dim) if meta.action_dim else (T - 1, None)
    if name in ("rewards", "success"):
        return (T - 1,)
    if name == "state":
        return (T, None)
    if name == "actions_raw":
        return (T - 1, None)
    return None


def fits(shape: tuple[int, ...], want: tuple[int | None, ...]) -> bool:
    return len(shape) == len(want) and all(w is None or s == w for s, w in zip(shape, want))


def read_episode_json(path: Path, rec: EpisodeRecord) -> dict:
    """``episode.json`` of the episode ``rec``, checked field by field (CorruptEpisodeError)."""
    if not path.parent.is_dir():
        raise CorruptEpisodeError(f"{path.parent}: episode folder missing (episode {rec.index})")
    if not path.is_file():
        raise CorruptEpisodeError(f"{path}: missing (episode {rec.index})")

    def bad(why: str) -> CorruptEpisodeError:
        return CorruptEpisodeError(f"{path}: {why}")

    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError, OSError) as exc:
        raise bad(f"corrupt episode description ({exc})") from None
    if not isinstance(info, dict):
        raise bad(f"must be a JSON object, got {type(info).__name__}")
    for key in ("index", "length", "arrays"):
        if key not in info:
            raise bad(f"missing field {key!r}")
    if info["index"] != rec.index or isinstance(info["index"], bool):
        raise bad(f"field 'index' is {info['index']!r}, meta.json says {rec.index}")
    if info["length"] != rec.length or isinstance(info["length"], bool):
        raise bad(f"field 'length' is {info['length']!r}, meta.json says {rec.length}")
    if not isinstance(info.get("instruction"), str | None):
        raise bad(f"field 'instruction' must be a string or null, got {info['instruction']!r}")
    files = info["arrays"]
    if not isinstance(files, dict):
        raise bad(f"field 'arrays' must be an object, got {type(files).__name__}")
    for name, desc in files.items():
        key = f"arrays.{name}"
        if not name or "/" in name or name.startswith("."):
            raise bad(f"field {key!r}: not an array name")
        if not isinstance(desc, dict):
            raise bad(f"field {key!r} must be an object, got {type(desc).__name__}")
        shape, dtype, digest = desc.get("shape"), desc.get("dtype"), desc.get("sha256")
        if not (
            isinstance(shape, list)
            and all(isinstance(d, int) and not isinstance(d, bool) and d >= 0 for d in shape)
        ):
            raise bad(f"field '{key}.shape' must be a list of sizes, got {shape!r}")
        if not isinstance(dtype, str):
            raise bad(f"field '{key}.dtype' must be a string, got {dtype!r}")
        if not (isinstance(digest, str) and len(digest) == 64):
            raise bad(f"field '{key}.sha256' must be a sha256 hex digest, got {digest!r}")
    return info
