"""Dataset metadata of an episode store (``meta.json``).

The metadata says how to read the actions: their names and bounds, the no-op action a_∅ of paper
section III-D (explicit, estimated from stationary segments, or absent), normalisation statistics,
and the deterministic train/val/test split.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

FORMAT = "sampo-episodes"
VERSION = 1
NOOP_SOURCES = ("explicit", "estimated", "absent")


@dataclass
class EpisodeRecord:
    """One episode's entry in ``meta.json``."""

    index: int
    length: int  # number of frames T
    name: str  # folder under episodes/


@dataclass
class DatasetMeta:
    fps: float
    image_shape: tuple[int, int, int]  # (H, W, 3)
    action_dim: int  # 0 for an action-free dataset
    action_names: list[str] = field(default_factory=list)
    action_low: list[float] = field(default_factory=list)
    action_high: list[float] = field(default_factory=list)
    noop_action: list[float] | None = None  # a_∅ in raw action units, or None when absent
    noop_source: str = "absent"
    noop_tolerance: float = 0.02  # ||norm(a) - norm(a_∅)||_inf below this marks a near-null step
    action_mean: list[float] = field(default_factory=list)
    action_std: list[float] = field(default_factory=list)
    splits: dict[str, list[int]] = field(default_factory=dict)
    episodes: list[EpisodeRecord] = field(default_factory=list)
    complete: bool = True
    source: str = ""  # e.g. "gym-pusht 0.1.8"
    fields: list[str] = field(
        default_factory=list
    )  # optional arrays present: rewards, success, state
    info: dict[str, Any] = field(default_factory=dict)  # free-form: collection settings, summary

    @property
    def action_free(self) -> bool:
        return self.action_dim == 0

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    @property
    def num_frames(self) -> int:
        return sum(e.length for e in self.episodes)

    def validate(self, where: str = "meta.json") -> None:
        def bad(key: str, why: str) -> ValueError:
            return ValueError(f"{where}: field {key!r}: {why}")

        if not (is_number(self.fps) and self.fps > 0):
            raise bad("fps", f"must be a positive number, got {self.fps!r}")
        shape = tuple(self.image_shape)
        if len(shape) != 3 or shape[2] != 3 or not all(_is_int(x) and x > 0 for x in shape):
            raise bad("image_shape", f"must be (H, W, 3), got {self.image_shape!r}")
        a = self.action_dim
        if not (_is_int(a) and a >= 0):
            raise bad("action_dim", f"must be an integer >= 0, got {a!r}")
        for key in ("action_names", "action_low", "action_high"):
            if a and len(getattr(self, key)) != a:
                raise bad(key, f"needs {a} entries (action_dim), got {len(getattr(self, key))}")
        for key in ("action_mean", "action_std"):
            if getattr(self, key) and len(getattr(self, key)) != a:
                raise bad(key, f"needs {a} entries (action_dim) or none, got {getattr(self, key)}")
        if a and any(lo >= hi for lo, hi in zip(self.action_low, self.action_high)):
            raise bad("action_low", "every lower bound must be below its upper bound")
        if self.noop_source not in NOOP_SOURCES:
            raise bad("noop_source", f"must be one of {NOOP_SOURCES}, got {self.noop_source!r}")
        if self.noop_action is not None and len(self.noop_action) != a:
            raise bad("noop_action", f"needs {a} entries, got {len(self.noop_action)}")
        if (self.noop_action is None) != (self.noop_source == "absent"):
            raise bad("noop_source", "must be 'absent' exactly when noop_action is null")
        if not (is_number(self.noop_tolerance) and self.noop_tolerance >= 0):
            raise bad("noop_tolerance", f"must be a number >= 0, got {self.noop_tolerance!r}")
        seen: set[int] = set()
        for k, e in enumerate(self.episodes):
            if e.length < 1:
                raise bad("episodes", f"episode {e.index} has length {e.length}")
            if e.index in seen:
                raise bad(f"episodes[{k}].index", f"episode {e.index} is listed twice")
            if not e.name or e.name in (".", "..") or "/" in e.name or "\\" in e.name:
                raise bad(f"episodes[{k}].name", f"must be a folder name, got {e.name!r}")
            seen.add(e.index)
        if self.complete and self.episodes and not self.splits:
            raise bad("splits", "missing or empty: a finished store assigns its episodes to "
                      "splits (train / val / test lists of episode indices)")  # fmt: skip
        for split, ids in self.splits.items():
            missing = sorted(set(ids) - seen)
            if missing:
                raise bad(
                    "splits",
                    f"split {split!r} lists episode(s) {missing[:5]} that 'episodes' does not",
                )
            if len(set(ids)) != len(ids):
                raise bad("splits", f"split {split!r} lists an episode twice")

    def to_json(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["image_shape"] = list(self.image_shape)
        return {"format": FORMAT, "version": VERSION, **d}

    @classmethod
    def from_json(cls, d: Any, where: str | Path = "meta.json") -> DatasetMeta:
        """Parse ``meta.json``; every wrong type or value is a ValueError naming the field."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: must be a JSON object, got a {_kind(d)}")
        if d.get("format") != FORMAT:
            raise ValueError(
                f"{where}: field 'format': expected {FORMAT!r}, got {d.get('format')!r}"
            )
        if d.get("version") != VERSION or isinstance(d.get("version"), bool):
            raise ValueError(f"{where}: field 'version': unsupported version {d.get('version')!r}")
        names = {f.name for f in dataclasses.fields(cls)}
        body = {k: v for k, v in d.items() if k not in ("format", "version")}
        unknown = sorted(set(body) - names)
        if unknown:
            raise ValueError(f"{where}: unknown field(s) {unknown}")
        missing = [n for n in REQUIRED if n not in body]
        if missing:
            raise ValueError(f"{where}: missing field(s) {missing}")
        for key, value in body.items():
            problem = _check_type(key, value)
            if problem:
                raise ValueError(f"{where}: field {problem}")
        body["image_shape"] = tuple(body["image_shape"])
        body["episodes"] = [EpisodeRecord(**e) for e in body["episodes"]]
        meta = cls(**body)
        meta.validate(str(where))
        return meta


REQUIRED = ("fps", "image_shape", "action_dim", "episodes")


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


def is_number(x: Any) -> bool:
    """A finite real number, not a boolean (a JSON field's check)."""
    return isinstance(x, numbers.Real) and not isinstance(x, bool) and math.isfinite(x)


def _kind(x: Any) -> str:
    for t, name in ((bool, "boolean"), (int, "number"), (float, "number"), (str, "string"),
                    (list, "list"), (dict, "object")):  # fmt: skip
        if isinstance(x, t):
            return name
    return "null" if x is None else type(x).__name__


def _list_of(check: Any, what: str):
    def f(v: Any) -> str | None:
        if not isinstance(v, list):
            return f"must be a list of {what}, got a {_kind(v)}"
        for i, x in enumerate(v):
            if not check(x):
                return f"entry {i} is {x!r}, expected {what}"
        return None

    return f


def _is_str(x: Any) -> bool:
    return isinstance(x, str)


def _record(e: Any) -> str | None:
    if not isinstance(e, dict):
        return f"must be an object, got a {_kind(e)}"
    if set(e) != {"index", "length", "name"}:
        return f"needs exactly the keys index, length, name, got {sorted(e)}"
    if not (_is_int(e["index"]) and e["index"] >= 0):
        return f"'index' must be an integer >= 0, got {e['index']!r}"
    if not _is_int(e["length"]):
        return f"'length' must be an integer, got {e['length']!r}"
    if not isinstance(e["name"], str):
        return f"'name' must be a string, got {e['name']!r}"
    return None


def _check_type(key: str, value: Any) -> str | None:
    """Why ``value`` is of the wrong JSON type for field ``key`` ("'key': why"), else None."""
    numbers, strings = _list_of(is_number, "numbers"), _list_of(_is_str, "strings")
    ints = _list_of(lambda x: _is_int(x) and x >= 0, "integers >= 0")
    why: str | None = None
    if key in ("fps", "noop_tolerance"):
        why = None if is_number(value) else f"must be a number, got {value!r}"
    elif key == "action_dim":
        why = None if _is_int(value) else f"must be an integer, got {value!r}"
    elif key == "image_shape":
        why = _list_of(_is_int, "integers")(value)
    elif key in ("action_names", "fields"):
        why = strings(value)
    elif key in ("action_low", "action_high", "action_mean", "action_std"):
        why = numbers(value)
    elif key == "noop_action":
        why = None if value is None else numbers(value)
    elif key in ("noop_source", "source"):
        why = None if isinstance(value, str) else f"must be a string, got {value!r}"
    elif key == "complete":
        why = None if isinstance(value, bool) else f"must be true or false, got {value!r}"
    elif key == "info":
        why = None if isinstance(value, dict) else f"must be an object, got a {_kind(value)}"
    elif key == "splits":
        if not isinstance(value, dict):
            why = f"must be an object of episode lists, got a {_kind(value)}"
        else:
            for name, ids in value.items():
                if ints(ids):
                    return f"'splits.{name}': {ints(ids)}"
    elif key == "episodes":
        if not isinstance(value, list):
            why = f"must be a list of episode records, got a {_kind(value)}"
        else:
            for i, e in enumerate(value):
                if _record(e):
                    return f"'episodes[{i}]': {_record(e)}"
    return None if why is None else f"{key!r}: {why}"
