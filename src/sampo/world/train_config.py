"""The configuration of ``sampo train`` for a SAMPO++ world model: the ``model``, ``train``,
``data`` and ``rollout`` (self-forcing schedule, Sec. III-E) sections, read from a YAML preset
with ``section.key=value`` overrides (:func:`load_world_config`)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from sampo.core.config import ConfigError, load_config, read_preset
from sampo.engine.config import TrainConfig
from sampo.world.config import WorldModelConfig
from sampo.world.self_forcing import RolloutScheduleConfig


@dataclass
class DataConfig:
    context: int = 2  # frames of real history a window starts with
    horizon: int = 6  # frames after the context (a window has context + horizon frames)
    stride: int = 1  # between window starts
    split: str = "train"
    eval_split: str = "val"
    eval_clips: int = 32  # held-out clips for the periodic CF Acc / one-step PSNR check (0: off)
    sample_clips: int = 2  # held-out clips rolled out over `horizon` steps for the sample videos
    cf_chunk: int = 1  # action-chunk length of the periodic CF Acc check (1: eq. 30 as written)


@dataclass
class WorldTrainConfig:
    model: WorldModelConfig = field(default_factory=WorldModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data: DataConfig = field(default_factory=DataConfig)
    # the self-forcing schedule of Sec. III-E (eq. 22-23), a pure function of the step
    rollout: RolloutScheduleConfig = field(default_factory=RolloutScheduleConfig)

    def validate(self) -> None:
        self.model.validate()
        self.train.validate()
        self.rollout.validate()
        if self.data.context < 1 or self.data.horizon < 1:
            raise ConfigError("data.context and data.horizon must be >= 1")


SECTIONS = ("model", "train", "data", "rollout")


# keys of ``data`` that a run writes into its config.yaml as a record of what it read
RUN_RECORD_KEYS = ("dir", "cache")


def load_world_config(preset: str | None, overrides: list[str] | None = None) -> WorldTrainConfig:
    """The ``model``, ``train`` and ``data`` sections of a preset, then ``section.key=value``
    overrides (``model.planner=single``, ``train.steps=500``). ``model.family=sampo`` gives the
    config of the conference baseline instead (``sampo.world.sampo``)."""
    from sampo.world.sampo.train import load_sampo_config, model_family

    family = model_family(preset, overrides)
    if family == "sampo":
        return load_sampo_config(preset, overrides)
    if family != "sampo++":
        raise ConfigError(f"model.family: must be sampo++ or sampo, got {family!r}")
    overrides = [o for o in overrides or [] if o.partition("=")[0].strip() != "model.family"]
    base: dict[str, Any] = {}
    if preset:
        raw = read_preset(preset)
        base = {k: raw[k] for k in SECTIONS if k in raw and raw[k] is not None}
        if isinstance(base.get("data"), dict):  # a run's own config.yaml as the preset: its
            # store and cache are the run's record; a new run takes them from --data / --cache
            base["data"] = {k: v for k, v in base["data"].items() if k not in RUN_RECORD_KEYS}
        if isinstance(base.get("model"), dict):
            base["model"] = {k: v for k, v in base["model"].items() if k != "family"}
        if not base:
            raise ConfigError(f"preset {preset!r} has none of the sections {SECTIONS}")
        if "rollout" in (base.get("train") or {}):
            raise ConfigError(
                f"preset {preset!r}: train.rollout is now a top-level rollout section"
            )
    for item in overrides or []:
        if item.startswith("train.rollout."):
            new = item.replace("train.rollout.", "rollout.", 1)
            raise ConfigError(
                f"override {item!r}: the self-forcing schedule is rollout.* ({new!r})"
            )
        if item.split("=", 1)[0].split(".", 1)[0] not in SECTIONS:
            raise ConfigError(f"override {item!r}: keys start with one of {SECTIONS}")
    return load_config(WorldTrainConfig, base=base, overrides=overrides)
