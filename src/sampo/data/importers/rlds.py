"""Open X-Embodiment and other RLDS datasets, as prepared by TensorFlow Datasets (TFDS).

On disk (one dataset version folder)::

    dataset_info.json                          name, splits with their shard lengths
    features.json                              the FeaturesDict of an episode
    <name>-<split>.tfrecord-00000-of-00064     TFRecord shards, one tf.train.Example per episode

The Example of an episode flattens the nested features with ``/``: every step field is one list
holding all T steps (``steps/observation/<camera>``: T encoded JPEG/PNG images;
``steps/action``: T * A floats; ``steps/is_first``, ``is_last``, ``is_terminal``: T int64;
``steps/reward``: T floats; ``steps/language_instruction``: T strings), and episode fields
(``episode_metadata/...``) one value each. Dtypes and shapes come from ``features.json``.

The camera is ``--camera KEY`` (a name under ``steps/observation``; default ``image``, else the
first image), the action ``--action-key KEY`` (default ``action``; a dict of actions, as some
datasets nest it, is concatenated in ``features.json`` order and the names recorded). Numeric
observations are kept as states (``--relative-to`` one of them), the language instruction per
episode. The shard lengths listed in dataset_info.json are checked (a partial download fails).
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sampo.core.io import read_json
from sampo.data.importers.base import EpisodeRef, Importer, SourceEpisode, SourceInfo
from sampo.data.importers.media import decode_image
from sampo.data.importers.tfrecord import ExampleReader, read_record, record_offsets

_SHARD = re.compile(r"^(?P<name>.+)-(?P<split>[^-]+)\.tfrecord-(?P<i>\d{5})-of-(?P<n>\d{5})$")


@dataclass
class Leaf:
    key: str  # flattened key, e.g. "steps/observation/image"
    kind: str  # image | tensor | text
    dtype: str
    shape: tuple[int, ...]
    encoding: str = "none"


def flatten_features(node: dict, prefix: str = "", where: str = "features.json") -> list[Leaf]:
    """The leaves of a TFDS features.json tree, keyed as in the serialized Example."""
    if "featuresDict" in node:
        out = []
        for name, child in node["featuresDict"].get("features", {}).items():
            out += flatten_features(child, f"{prefix}{name}/", where)
        return out
    key = prefix.rstrip("/")
    if "sequence" in node:
        return flatten_features(node["sequence"]["feature"], prefix, where)
    # (kind, default dtype, the field naming its encoding, default encoding)
    for kind, dtype, enc, enc_default in (
        ("image", "uint8", "encodingFormat", "png"),
        ("tensor", "float32", "encoding", "none"),
    ):
        if kind in node:
            spec = node[kind]
            dims = _dims(spec, where, key)
            return [Leaf(key, kind, spec.get("dtype", dtype), dims, spec.get(enc, enc_default))]
    if "text" in node:
        return [Leaf(key, "text", "string", ())]
    if "classLabel" in node:
        return [Leaf(key, "tensor", "int64", ())]
    raise ValueError(f"{where}: feature {key!r}: unsupported feature type {sorted(node)}")


def _dims(spec: dict, where: str, key: str) -> tuple[int, ...]:
    dims = spec.get("shape", {}).get("dimensions", [])
    try:
        return tuple(int(d) for d in dims)
    except ValueError:
        raise ValueError(f"{where}: feature {key!r}: bad shape {dims}") from None


class RldsImporter(Importer):
    name = "rlds"

    def _load_schema(self) -> None:
        if hasattr(self, "_leaves"):
            return
        root = self.src if self.src.is_dir() else self.src.parent
        self.root = root
        feats = read_json(root / "features.json", "TFDS features.json")
        self.ds_info = read_json(root / "dataset_info.json", "TFDS dataset_info.json")
        self._leaves = {
            lf.key: lf for lf in flatten_features(feats, where=str(root / "features.json"))
        }
        where = root / "features.json"
        obs = [k for k in self._leaves if k.startswith("steps/observation/")]
        self.cameras = [k.split("/", 2)[2] for k in obs if self._leaves[k].kind == "image"]
        if not self.cameras:
            raise ValueError(f"{where}: no image feature under 'steps/observation'")
        default = "image" if "image" in self.cameras else self.cameras[0]
        self.camera = self.pick_camera(self.cameras, default, str(where))
        akey = f"steps/{self.opts.action_key or 'action'}"
        self.action_leaves = [
            lf for k, lf in self._leaves.items() if k == akey or k.startswith(akey + "/")
        ]
        if self.opts.action_key and not self.action_leaves:
            raise ValueError(f"{where}: no feature {akey!r} (--action-key)")
        for lf in self.action_leaves:
            if lf.kind != "tensor" or lf.dtype == "string":
                raise ValueError(f"{where}: action feature {lf.key!r} is not a numeric tensor")
        self.state_leaves = [
            self._leaves[k]
            for k in obs
            if self._leaves[k].kind == "tensor"
            and self._leaves[k].dtype not in ("string",)
            and len(self._leaves[k].shape) <= 1
        ]

    def _shards(self) -> list[tuple[Path, str]]:
        files = []
        for p in sorted(self.root.iterdir()):
            m = _SHARD.match(p.name)
            if m:
                files.append((int(m["i"]), m["split"], p))
        if not files:
            raise FileNotFoundError(
                f"{self.root}: no TFDS shards (<name>-<split>.tfrecord-XXXXX-of-YYYYY)"
            )
        order = {"train": 0, "val": 1, "validation": 1, "test": 2}
        files.sort(key=lambda x: (order.get(x[1], 3), x[1], x[0]))
        return [(p, s) for _, s, p in files]

    def info(self) -> SourceInfo:
        self._load_schema()
        adim = sum(int(np.prod(lf.shape)) for lf in self.action_leaves)
        names = []
        for lf in self.action_leaves:
            base = lf.key[len("steps/") :]
            n = int(np.prod(lf.shape))
            names += [base] if n == 1 else [f"{base}[{k}]" for k in range(n)]
        return SourceInfo(
            source=f"RLDS / TFDS {self.ds_info.get('name', '?')} {self.ds_info.get('version', '')}",
            fps=10.0,
            action_dim=adim,
            action_names=names,
            state_dims={
                lf.key.split("/", 2)[2]: int(np.prod(lf.shape)) for lf in self.state_leaves
            },
            cameras=self.cameras,
            camera=self.camera,
            info={
                "dataset": self.ds_info.get("name"),
                "version": self.ds_info.get("version"),
                "action_keys": [lf.key for lf in self.action_leaves],
                "fps_note": "not stored in RLDS; 10 assumed unless --fps",
            },
        )

    def _shard_lengths(self) -> dict[str, list[int]]:
        out = {}
        for s in self.ds_info.get("splits", []):
            if "shardLengths" in s:
                out[s.get("name", "")] = [int(x) for x in s["shardLengths"]]
        return out

    def refs(self) -> Iterator[EpisodeRef]:
        self._load_schema()
        lengths = self._shard_lengths()
        for path, split in self._shards():
            offs = record_offsets(path)
            idx = int(_SHARD.match(path.name)["i"])
            want = lengths.get(split)
            if want is not None and idx < len(want) and want[idx] != len(offs):
                raise ValueError(
                    f"{path}: {len(offs)} episodes, dataset_info.json field 'shardLengths' "
                    f"says {want[idx]} (incomplete download?)"
                )
            for k, off in enumerate(offs):
                yield EpisodeRef(
                    key=f"{path.name}#{k}",
                    where=f"{path} (record {k}, byte {off})",
                    split="val" if split == "validation" else split,
                    payload=(path, off),
                )

    def _values(self, ex: ExampleReader, lf: Leaf, T: int | None) -> np.ndarray | list:
        if lf.kind == "image":
            return ex.bytes_list(lf.key, count=T)
        if lf.kind == "text" or lf.dtype == "string":
            return ex.bytes_list(lf.key, count=T)
        if lf.encoding not in ("none", ""):
            raise ValueError(
                f"{ex.where}: feature {lf.key!r}: encoding {lf.encoding!r} unsupported"
            )
        shape = (-1 if T is None else T, *lf.shape)
        if lf.dtype.startswith(("float", "bfloat")):
            return ex.floats(lf.key, shape)
        return ex.ints(lf.key, shape)

    def load(self, ref: EpisodeRef) -> SourceEpisode:
        path, off = ref.payload
        ex = ExampleReader(path, off, read_record(path, off))
        cam_key = f"steps/observation/{self.camera}"
        images = self._values(ex, self._leaves[cam_key], None)
        T = len(images)
        if T < 2:
            raise ValueError(f"{ex.where}: feature {cam_key!r} holds {T} step(s)")
        frames = np.stack(
            [
                self.resize(decode_image(b, f"{ex.where}: {cam_key}[{t}]", self.min_side))
                for t, b in enumerate(images)
            ]
        )
        shape = self._leaves[cam_key].shape
        if shape and tuple(frames.shape[1:3]) != tuple(shape[:2]) and not self.opts.resize:
            raise ValueError(
                f"{ex.where}: feature {cam_key!r} images are {frames.shape[1:3]}, features.json "
                f"says {shape[:2]}"
            )
        actions = None
        if self.action_leaves:
            parts = [
                np.asarray(self._values(ex, lf, T), np.float32).reshape(T, -1)
                for lf in self.action_leaves
            ]
            actions = np.concatenate(parts, axis=1)
        states = {
            lf.key.split("/", 2)[2]: np.asarray(self._values(ex, lf, T), np.float32).reshape(T, -1)
            for lf in self.state_leaves
        }
        instruction = None
        for key in ("steps/language_instruction", "episode_metadata/language_instruction"):
            if key in self._leaves and ex.has(key):
                texts = [b.decode("utf-8", "replace") for b in ex.bytes_list(key)]
                instruction = next((t for t in texts if t), None)
                break
        rewards = None
        if "steps/reward" in self._leaves and ex.has("steps/reward"):
            rewards = np.asarray(self._values(ex, self._leaves["steps/reward"], T), np.float32)
        extras = {}
        for flag in ("is_first", "is_last", "is_terminal"):
            key = f"steps/{flag}"
            if key in self._leaves and ex.has(key):
                extras[flag] = np.asarray(self._values(ex, self._leaves[key], T)).astype(bool)
        if "is_first" in extras and not extras["is_first"][0]:
            raise ValueError(f"{ex.where}: feature 'steps/is_first' is false on the first step")
        return SourceEpisode(
            frames=frames,
            actions=actions,
            states=states,
            instruction=instruction,
            rewards=rewards,
            extras=extras,
        )
