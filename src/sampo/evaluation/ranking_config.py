"""The settings of ``sampo simulate`` (:class:`RankingConfig`) and what follows from them for a
model: how the imagined coverage is scored, where the agent position inside the model comes
from, and the resume key of a policy's cached part (:mod:`sampo.evaluation.policy_ranking`)."""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field

from sampo.control.pusht_policies import CAMERA_POLICIES
from sampo.core.config import ConfigError
from sampo.evaluation.imagined_score import IMAGINED_SCORES, resolve_score
from sampo.evaluation.pusht_world import PushTWorld

AGENT_SOURCES = ("auto", "head", "detector")


@dataclass
class RankingConfig:
    policies: list[str] = field(default_factory=lambda: list(CAMERA_POLICIES))
    episodes: int = 10
    steps: int = 100  # actions per episode at most
    chunk: int = 8  # L: actions per policy query (open loop within a chunk)
    seed: int = 0
    context: int = 2  # Tc real frames the model starts from
    ode_steps: list[int] = field(default_factory=list)  # per scale; empty: the model's
    batch: int = 10  # imagined episodes per batched vector env
    videos: int = 1  # episodes per policy written as side-by-side videos
    agent_source: str = "auto"  # the agent position inside the model: auto | head | detector
    imagined_score: str = "auto"  # the imagined coverage from: auto | reward | detector
    inference: list[str] = field(default_factory=list)  # model.KEY=VALUE, as sampo eval's

    def validate(self) -> None:
        for key in ("episodes", "steps", "chunk", "context", "batch"):
            if getattr(self, key) < 1:
                raise ConfigError(f"simulate.{key}: must be >= 1, got {getattr(self, key)}")
        for key in ("seed", "videos"):
            if getattr(self, key) < 0:
                raise ConfigError(f"simulate.{key}: must be >= 0, got {getattr(self, key)}")
        if any("," in p for p in self.policies):
            raise ConfigError(
                f"simulate.policies: names are separated by spaces, not commas, got {self.policies}"
            )
        bad = [p for p in self.policies if p not in CAMERA_POLICIES]
        if bad:
            raise ConfigError(
                f"simulate.policies: unknown {bad}; choose from {', '.join(CAMERA_POLICIES)}"
            )
        if len(self.policies) < 2 or len(set(self.policies)) != len(self.policies):
            raise ConfigError(f"simulate.policies: need >= 2 distinct names, got {self.policies}")
        for key, choices in (("agent_source", AGENT_SOURCES), ("imagined_score", IMAGINED_SCORES)):
            if getattr(self, key) not in choices:
                raise ConfigError(
                    f"simulate.{key}: must be one of {'|'.join(choices)}, "
                    f"got {getattr(self, key)!r}"
                )


def score_kind(world: PushTWorld, cfg: RankingConfig) -> str:
    """``reward`` or ``detector`` (:func:`sampo.evaluation.imagined_score.resolve_score`)."""
    return resolve_score(cfg.imagined_score, world.heads, world.no_head("reward"),
                         str(world.checkpoint))  # fmt: skip


def uses_head(world: PushTWorld, cfg: RankingConfig) -> bool:
    """Whether the proprioception head gives the agent position inside the model (and so the
    policies get ``agent_pos`` in both runs): ``auto`` uses it where the model has one."""
    if cfg.agent_source == "head" and not world.heads["proprio"]:
        raise ValueError(
            f"simulate.agent_source=head: the model has no proprioception head "
            f"({world.no_head('proprio')})"
        )
    return world.heads["proprio"] and cfg.agent_source != "detector"


def fingerprint(world: PushTWorld, cfg: RankingConfig, name: str) -> str:
    keys = {**asdict(cfg), "policies": [name], **world.resume_keys(),
            "score": score_kind(world, cfg)}  # fmt: skip
    if not keys["inference"]:  # the key of runs made before the option existed
        keys.pop("inference")
    return hashlib.sha256(json.dumps(keys, sort_keys=True).encode()).hexdigest()[:16]
