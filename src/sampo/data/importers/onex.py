"""The 1X world-model challenge data (1X Technologies, EVE humanoid), three releases.

- **Raw video v2.0** (``worldmodel_raw_data``, ``train_v2.0`` / ``val_v2.0``): per shard ``k``,
  ``video_{k}.mp4`` (512x512, one frame per index), ``segment_idx_{k}.bin`` (int32 per frame),
  ``states_{k}.bin`` (float32, 25 per frame: 21 joint angles, 2 hand closures, linear and angular
  velocity) and ``metadata_{k}.json`` (``shard_num_frames``); ``metadata.json`` holds ``hz``
  (30). Imported as frames: an episode is a run of frames with one segment index (split into
  pieces of ``--max-length`` frames when given). There are no separate actions: the stored
  action is the next state, a_t = s_{t+1} (what the robot reached, i.e. commanded), with the
  state s_t beside it; ``--relative-to state`` stores s_{t+1} - s_t. The 1X protocol takes
  ``--resize 256``.
- **Tokens v2.0** (``worldmodel``, ``video_{k}.bin`` Cosmos DV8x8x8 tokens of 17-frame windows)
  and **tokens v1.1** (``video.bin``: (N, 16, 16) MAGVIT2 tokens of ``metadata.json``'s
  ``token_dtype``, ``segment_ids.bin`` int32, ``actions/<name>.bin`` float32: ``joint_pos``
  (N, 21), ``driving_command`` (N, 2), ``neck_desired``, ``l_hand_closure``, ``r_hand_closure``
  (N, 1)): there are no pixels to import; decoding the tokens needs 1X's tokenizer (MAGVIT2
  ``magvit2.ckpt`` or NVIDIA's Cosmos tokenizer), which sampo does not ship. These variants are
  imported as segments: ``OUT/tokens.json`` and ``OUT/segments/NNNNNN.npz`` with the per-frame
  actions (v1.1) or states (v2.0) and, for v1.1, the tokens; not an episode store.
"""

from __future__ import annotations

import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
from tqdm import tqdm

from sampo.core.io import atomic_write_json, read_json
from sampo.core.lock import dir_entries
from sampo.data.importers.base import (
    EpisodeRef,
    Importer,
    SourceEpisode,
    SourceInfo,
    import_settings,
)
from sampo.data.importers.media import iter_video

STATE_NAMES = [
    "HIP_YAW",
    "HIP_ROLL",
    "HIP_PITCH",
    "KNEE_PITCH",
    "ANKLE_ROLL",
    "ANKLE_PITCH",
    "LEFT_SHOULDER_PITCH",
    "LEFT_SHOULDER_ROLL",
    "LEFT_SHOULDER_YAW",
    "LEFT_ELBOW_PITCH",
    "LEFT_ELBOW_YAW",
    "LEFT_WRIST_PITCH",
    "LEFT_WRIST_ROLL",
    "RIGHT_SHOULDER_PITCH",
    "RIGHT_SHOULDER_ROLL",
    "RIGHT_SHOULDER_YAW",
    "RIGHT_ELBOW_PITCH",
    "RIGHT_ELBOW_YAW",
    "RIGHT_WRIST_PITCH",
    "RIGHT_WRIST_ROLL",
    "NECK_PITCH",
    "L_HAND_CLOSURE",
    "R_HAND_CLOSURE",
    "LINEAR_VELOCITY",
    "ANGULAR_VELOCITY",
]
V11_ACTIONS = {
    "joint_pos": 21,
    "driving_command": 2,
    "neck_desired": 1,
    "l_hand_closure": 1,
    "r_hand_closure": 1,
}
_SHARD = re.compile(r"^segment_idx_(\d+)\.bin$")


def _memmap(path: Path, dtype, shape: tuple[int, ...], field: str) -> np.ndarray:
    if not path.exists():
        raise FileNotFoundError(f"{path}: missing ({field})")
    want = int(np.prod(shape)) * np.dtype(dtype).itemsize
    size = path.stat().st_size
    if size != want:
        raise ValueError(
            f"{path}: {size} bytes, {field} says {shape[0]} frames ({want} bytes of "
            f"{np.dtype(dtype).name} {shape})"
        )
    return np.memmap(path, dtype=dtype, mode="r", shape=shape)


def _runs(seg: np.ndarray, max_length: int | None) -> list[tuple[int, int, int]]:
    """(segment id, start, end) of the runs of equal ids, cut into pieces of max_length."""
    seg = np.asarray(seg)
    if len(seg) == 0:
        return []
    cuts = np.flatnonzero(np.diff(seg)) + 1
    starts = np.concatenate([[0], cuts])
    ends = np.concatenate([cuts, [len(seg)]])
    out = []
    for a, b in zip(starts.tolist(), ends.tolist()):
        step = max_length or (b - a)
        for s in range(a, b, step):
            if min(s + step, b) - s >= 2:
                out.append((int(seg[a]), s, min(s + step, b)))
    return out


class OneXImporter(Importer):
    name = "1x"

    def __init__(self, src, opts):
        super().__init__(src, opts)
        shards = sorted(
            int(m[1]) for p in self.src.glob("segment_idx_*.bin") if (m := _SHARD.match(p.name))
        )
        self.shards = shards
        if shards and (self.src / f"video_{shards[0]}.mp4").exists():
            self.variant = "raw-v2.0"
        elif shards and (self.src / f"video_{shards[0]}.bin").exists():
            self.variant = "tokens-v2.0"
        elif (self.src / "video.bin").exists() and (self.src / "segment_ids.bin").exists():
            self.variant = "tokens-v1.1"
        else:
            raise FileNotFoundError(
                f"{self.src}: not a 1X world-model folder (expected video_K.mp4 + "
                "segment_idx_K.bin + states_K.bin, or video.bin + segment_ids.bin + actions/)"
            )
        self.meta = read_json(self.src / "metadata.json", "1X metadata.json")
        self._decoder: dict[str, Any] | None = None

    # ------------------------------------------------------------------ v2.0 shards
    def _shard(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        mpath = self.src / f"metadata_{k}.json"
        m = read_json(mpath, "1X shard metadata")
        if "shard_num_frames" not in m:
            raise ValueError(f"{mpath}: missing field 'shard_num_frames'")
        n = int(m["shard_num_frames"])
        field = f"{mpath.name} field 'shard_num_frames'"
        seg = _memmap(self.src / f"segment_idx_{k}.bin", np.int32, (n,), field)
        states = _memmap(self.src / f"states_{k}.bin", np.float32, (n, 25), field)
        return seg, states

    def info(self) -> SourceInfo:
        return SourceInfo(
            source=f"1X world model {self.variant}",
            fps=float(self.meta.get("hz", 30)),
            fps_recorded="hz" in self.meta,
            action_dim=25,
            action_names=[f"next_{n}" for n in STATE_NAMES],
            state_dims={"state": 25},
            info={
                "variant": self.variant,
                "action": "a_t = s_{t+1} (next state)",
                "shards": len(self.shards),
            },
        )

    def refs(self) -> Iterator[EpisodeRef]:
        for k in self.shards:
            seg, _ = self._shard(k)
            for sid, a, b in _runs(seg, self.opts.max_length):
                yield EpisodeRef(
                    key=f"shard {k} segment {sid} [{a}:{b}]",
                    where=f"{self.src / f'video_{k}.mp4'} (frames {a}:{b})",
                    payload=(k, sid, a, b),
                )

    def _frames(self, k: int, a: int, b: int) -> np.ndarray:
        path = self.src / f"video_{k}.mp4"
        d = self._decoder
        if d is None or d["shard"] != k or d["next"] > a:
            if d is not None:
                d["it"].close()
            d = self._decoder = {
                "shard": k,
                "it": iter_video(path, str(path), min_side=self.min_side),
                "next": 0,
            }
        out = []
        while d["next"] < b:
            try:
                _, img = next(d["it"])
            except StopIteration:
                raise ValueError(
                    f"{path}: video ends at frame {d['next']}, segment_idx_{k}.bin has frames up "
                    f"to {b} (truncated video?)"
                ) from None
            if d["next"] >= a:
                out.append(self.resize(img))
            d["next"] += 1
        return np.stack(out)

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        k, sid, a, b = ref.payload
        _, states = self._shard(k)
        s = np.asarray(states[a:b], dtype=np.float32)
        if not np.isfinite(s).all():
            raise ValueError(f"{self.src / f'states_{k}.bin'}: frames {a}:{b} hold NaN or inf")
        return SourceEpisode(
            frames=self._frames(k, a, b),
            actions=s[1:],
            states={"state": s},
            extras={"segment_id": np.array([sid], np.int64)},
        )

    def close(self) -> None:
        if self._decoder is not None:
            self._decoder["it"].close()
            self._decoder = None

    # ------------------------------------------------------------------ token variants
    def run(self, out: str | Path, progress: bool = True) -> dict[str, Any]:
        if self.variant == "raw-v2.0":
            return super().run(out, progress)
        return self._run_tokens(Path(out), progress)

    def _v11(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        mpath = self.src / "metadata.json"
        for key in ("num_images", "s"):
            if key not in self.meta:
                raise ValueError(f"{mpath}: missing field {key!r}")
        n, s = int(self.meta["num_images"]), int(self.meta["s"])
        dtype = np.dtype(self.meta.get("token_dtype", "uint32"))
        field = "metadata.json field 'num_images'"
        tokens = _memmap(self.src / "video.bin", dtype, (n, s, s), field)
        seg = _memmap(self.src / "segment_ids.bin", np.int32, (n,), field)
        adir = self.src / "actions"
        names = [k for k in V11_ACTIONS if (adir / f"{k}.bin").exists()]
        names += sorted(p.stem for p in adir.glob("*.bin") if p.stem not in V11_ACTIONS)
        parts, labels = [], []
        for name in names:
            path = adir / f"{name}.bin"
            dim = V11_ACTIONS.get(name) or max(1, path.stat().st_size // (4 * max(n, 1)))
            parts.append(np.asarray(_memmap(path, np.float32, (n, dim), field)))
            labels += [name] if dim == 1 else [f"{name}[{j}]" for j in range(dim)]
        actions = np.concatenate(parts, 1) if parts else np.zeros((n, 0), np.float32)
        return tokens, seg, actions, labels

    def _run_tokens(self, out: Path, progress: bool) -> dict[str, Any]:
        settings = import_settings(self.name, self.src, self.opts)
        head = out / "tokens.json"
        if head.exists():
            old = read_json(head, "1X token import")
            if old.get("import") != settings:
                raise ValueError(f"{head}: imported with other settings; choose another --out")
            if old.get("complete"):
                return old
        elif dir_entries(out):
            raise ValueError(f"{out}: directory exists and is not a 1X token import")
        if self.variant == "tokens-v1.1":
            tokens, seg, actions, labels = self._v11()
            shards = [(None, seg, actions, tokens)]
            tokenizer = "MAGVIT2 (magvit2.ckpt of the 1X v1.1 release), 16x16 tokens per frame"
        else:
            shards = [(k, *self._shard(k), None) for k in self.shards]
            labels = list(STATE_NAMES)
            tokenizer = "NVIDIA Cosmos-Tokenizer-DV8x8x8 (17-frame windows, in video_K.bin)"
        header = {
            "format": "sampo-1x-tokens",
            "variant": self.variant,
            "import": settings,
            "hz": float(self.meta.get("hz", 30)),
            "tokenizer": tokenizer,
            "note": "no pixels: decoding the tokens to frames needs 1X's tokenizer, which sampo "
            "does not ship; import the raw-video release for an episode store",
            "fields": labels,
            "segments": [],
            "complete": False,
        }
        atomic_write_json(head, header)
        seg_dir = out / "segments"
        seg_dir.mkdir(parents=True, exist_ok=True)
        jobs = [
            (k, sid, a, b, arr, tok)
            for k, seg, arr, tok in shards
            for sid, a, b in _runs(seg, self.opts.max_length)
        ][: self.opts.limit]
        for i, (k, sid, a, b, arr, tok) in enumerate(
            tqdm(jobs, desc="import 1x tokens", unit="seg", disable=not progress)
        ):
            path = seg_dir / f"{i:06d}.npz"
            header["segments"].append(
                {
                    "index": i,
                    "shard": k,
                    "segment_id": sid,
                    "start": a,
                    "length": b - a,
                    "file": f"segments/{path.name}",
                }
            )
            if path.exists():
                continue
            arrays = {("actions" if tok is not None else "state"): np.asarray(arr[a:b])}
            if tok is not None:
                arrays["tokens"] = np.asarray(tok[a:b])
            fd, tmp = tempfile.mkstemp(dir=seg_dir, suffix=".npz.tmp")
            with os.fdopen(fd, "wb") as f:
                np.savez(f, **arrays)
            os.replace(tmp, path)
        header["complete"] = True
        atomic_write_json(head, header)
        return header
