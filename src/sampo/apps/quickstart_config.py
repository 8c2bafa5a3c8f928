"""The configs of the quickstart's stages: the preset's sections, then ``section.key=value``
overrides, then ``--episodes`` / ``--seed``.

An override names the preset section it belongs to, as in the preset file itself:
``collect.episodes=8``, ``tokenizer.train.steps=300``, ``encode.batch_size=16``, and the world
model's ``model.*`` / ``train.*`` / ``data.*`` / ``rollout.*`` (``train.steps=500``, the same
keys ``sampo train`` takes). Every section is read and validated before any stage starts, so a
typo fails at once with the key named.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sampo.core.config import ConfigError, load_config, read_preset

PRESET = "pusht-quick"
STAGE_SECTIONS = ("collect", "tokenizer", "encode")  # the world model's: WORLD_SECTIONS


@dataclass
class QuickstartConfigs:
    """What each stage runs with (``collect``: ``CollectConfig``, ``tokenizer``:
    ``TokenizerTrainConfig``, ``encode``: ``EncodeConfig``, ``world``: ``WorldTrainConfig``)."""

    collect: Any
    tokenizer: Any
    encode: Any
    world: Any


def split_overrides(overrides: list[str] | None) -> dict[str, list[str]]:
    """The overrides by stage: ``collect`` / ``tokenizer`` / ``encode`` with their section's
    prefix removed, ``world`` as given; ConfigError on one that names no section."""
    from sampo.world.train_config import SECTIONS as WORLD_SECTIONS

    routed: dict[str, list[str]] = {"collect": [], "tokenizer": [], "encode": [], "world": []}
    for item in overrides or []:
        key, eq, _ = item.partition("=")
        section, dot, rest = key.strip().partition(".")
        if not eq:
            raise ConfigError(f"override {item!r}: expected section.key=value")
        if section in STAGE_SECTIONS and dot and rest:
            routed[section].append(item.strip().partition(".")[2])
        elif section in WORLD_SECTIONS and dot and rest:
            routed["world"].append(item)
        else:
            names = ", ".join(f"{s}." for s in STAGE_SECTIONS + WORLD_SECTIONS)
            raise ConfigError(
                f"override {item!r}: a quickstart override starts with the preset section it "
                f"sets ({names}), e.g. train.steps=500 or tokenizer.train.steps=300"
            )
    return routed


def quickstart_configs(
    preset: str = PRESET,
    overrides: list[str] | None = None,
    episodes: int | None = None,
    seed: int | None = None,
) -> QuickstartConfigs:
    """Every stage's config from ``preset`` and ``overrides`` (see the module docstring);
    ``episodes`` / ``seed`` (the command's flags), when given, win over ``collect.*``."""
    from sampo.data.pusht import CollectConfig
    from sampo.tokenizer.cache import EncodeConfig
    from sampo.tokenizer.config import load_tokenizer_config
    from sampo.world.train import load_world_config

    routed = split_overrides(overrides)
    raw = read_preset(preset)

    def section(name: str, build):
        try:
            return build(routed[name])
        except ConfigError as exc:  # the overrides were given without the section's prefix
            raise ConfigError(f"quickstart section {name!r}: {exc}") from None

    collect = section(
        "collect", lambda o: load_config(CollectConfig, base=dict(raw.get("collect") or {}),
                                         overrides=o)
    )  # fmt: skip
    if episodes is not None:
        collect.episodes = episodes
    if seed is not None:
        collect.seed = seed
    return QuickstartConfigs(
        collect=collect,
        tokenizer=section("tokenizer", lambda o: load_tokenizer_config(preset, o)),
        encode=section(
            "encode",
            lambda o: load_config(EncodeConfig, base=dict(raw.get("encode") or {}), overrides=o),
        ),  # fmt: skip
        world=load_world_config(preset, routed["world"]),
    )


def preset_record(preset: str) -> str:
    """How a run records its preset: a shipped name as it is, a YAML file as its absolute path
    (a relative one would mean nothing from another directory)."""
    path = Path(preset)
    return str(path.resolve()) if path.suffix in (".yaml", ".yml") else preset
