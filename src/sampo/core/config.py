"""Typed configuration: dataclasses, YAML presets shipped in ``sampo/configs``, key=value overrides.

Every command builds its config the same way::

    cfg = load_config(CollectConfig, preset="pusht-default", overrides=["episodes=10"])

The dataclass is the schema (OmegaConf structured config): an unknown key or a value of the
wrong type raises :class:`ConfigError` naming the key and where it came from, before any work
starts. A dataclass may define ``validate(self)`` for checks across fields; it runs last.

A preset file may hold the config at its top level, or several sections keyed by the name a
command asks for (``section="tokenizer"``).
"""

from __future__ import annotations

import dataclasses
import math
from importlib import resources
from pathlib import Path
from typing import Any, TypeVar

import yaml
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigKeyError, OmegaConfBaseException

T = TypeVar("T")


class ConfigError(ValueError):
    """A config could not be built: unknown key, wrong type, missing preset or bad value."""


def preset_dir() -> Path:
    """The folder of YAML presets shipped inside the package."""
    return Path(str(resources.files("sampo") / "configs"))


def list_presets() -> list[str]:
    return sorted(p.stem for p in preset_dir().glob("*.yaml"))


def _preset_path(preset: str) -> Path:
    path = Path(preset)
    if path.suffix in (".yaml", ".yml"):
        if not path.is_file():
            raise ConfigError(f"--preset {preset}: file not found")
        return path
    shipped = preset_dir() / f"{preset}.yaml"
    if not shipped.exists():
        raise ConfigError(
            f"unknown preset {preset!r}; shipped presets: {', '.join(list_presets())}"
        )
    return shipped


def read_yaml_mapping(path: str | Path, what: str) -> dict[str, Any]:
    """The mapping a YAML file holds (``{}`` for an empty file); ConfigError naming the file when
    it is not valid YAML or not a mapping (``what`` names the kind of file in that message)."""
    path = Path(path)
    try:
        data = yaml.safe_load(path.read_text()) or {}
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: a {what} must be a mapping of keys to values")
    return data


def read_preset(preset: str, section: str | None = None) -> dict[str, Any]:
    """The raw mapping of a preset (a shipped name or a path to a YAML file)."""
    path = _preset_path(preset)
    data = read_yaml_mapping(path, "preset")
    if section is not None:
        if section not in data:
            raise ConfigError(f"{path}: preset has no section {section!r} (has: {sorted(data)})")
        data = data[section] or {}
    return data


def _describe(exc: OmegaConfBaseException, origin: str, schema: Any = None) -> str:
    key = getattr(exc, "full_key", None) or getattr(exc, "key", None)
    msg = str(exc).splitlines()[0]
    if "is not a ListConfig" in msg:  # a scalar where a list belongs
        msg = "must be a list, written [a,b,...] (e.g. [2,2,2,2])"
    elif isinstance(exc, ConfigKeyError) and key and schema is not None and "Did you" not in msg:
        parent = str(key).rpartition(".")[0]
        node = OmegaConf.select(schema, parent) if parent else schema
        if isinstance(node, DictConfig):
            msg += f"; the keys of {parent or 'this config'}: {', '.join(sorted(map(str, node)))}"
    return f"{origin}: config key {key!r}: {msg}" if key else f"{origin}: {msg}"


def load_config(
    cls: type[T],
    preset: str | None = None,
    overrides: list[str] | None = None,
    section: str | None = None,
    base: dict[str, Any] | None = None,
) -> T:
    """Build a validated ``cls`` instance from defaults, then ``base``, a preset, then overrides."""
    if not dataclasses.is_dataclass(cls):
        raise TypeError(f"{cls} is not a dataclass")
    schema = OmegaConf.structured(cls)
    OmegaConf.set_struct(schema, True)
    layers: list[tuple[str, Any]] = []
    if base:
        layers.append(("defaults", base))
    if preset:
        layers.append((f"preset {preset!r}", read_preset(preset, section)))
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"override {item!r}: expected key=value")
        try:
            layer = OmegaConf.from_dotlist([item])
        except (yaml.YAMLError, OmegaConfBaseException) as exc:
            why = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise ConfigError(
                f"override {item!r}: the value is not valid YAML ({why}; "
                "quote it, or close its brackets)"
            ) from None
        layers.append((f"override {item!r}", layer))
    merged = schema
    for origin, layer in layers:
        try:
            merged = OmegaConf.merge(merged, layer)
        except OmegaConfBaseException as exc:
            raise ConfigError(_describe(exc, origin, schema)) from None
    try:
        obj = OmegaConf.to_object(merged)
    except OmegaConfBaseException as exc:
        raise ConfigError(_describe(exc, cls.__name__)) from None
    check_finite(obj)
    validate = getattr(obj, "validate", None)
    if callable(validate):
        validate()
    return obj  # type: ignore[return-value]


def check_finite(obj: Any, prefix: str = "") -> None:
    """Refuse a NaN or an infinity anywhere in a config dataclass (nested dataclasses, lists and
    dicts included): ``ConfigError`` naming the dotted key. No sampo setting takes one, and a
    non-finite value would otherwise surface hours later as NaN weights or a failed save."""
    if dataclasses.is_dataclass(obj):
        items = ((f.name, getattr(obj, f.name)) for f in dataclasses.fields(obj))
    elif isinstance(obj, dict):
        items = ((str(k), v) for k, v in obj.items())
    elif isinstance(obj, (list, tuple)):
        items = ((f"[{i}]", v) for i, v in enumerate(obj))
    else:
        if isinstance(obj, float) and not math.isfinite(obj):
            raise ConfigError(f"{prefix}: must be a finite number, got {obj}")
        return
    for name, value in items:
        key = f"{prefix}{name}" if not prefix or name.startswith("[") else f"{prefix}.{name}"
        check_finite(value, key)


def to_dict(cfg: Any) -> dict[str, Any]:
    """A plain, JSON/YAML-serialisable dict of a config dataclass."""
    return dataclasses.asdict(cfg)


def save_config(cfg: Any, path: str | Path) -> None:
    """Write a config as YAML, atomically."""
    from sampo.core.io import atomic_write_text

    atomic_write_text(Path(path), yaml.safe_dump(to_dict(cfg), sort_keys=False))
