"""Typed configs of the conference model SAMPO (``model.family=sampo``), the discrete baseline of
every table of the paper, kept reproducible beside SAMPO++.

What SAMPO++ replaced, per the paper's introduction, is what this model keeps: discrete
next-scale prediction (cross-entropy over codebook indices, coarse to fine within a frame, causal
over frames) instead of scale-wise flow matching; a single temporal state shared by all scales
instead of the multi-scale planner; affine (adaLN) action conditioning instead of ACVF;
scale-index rotary coordinates instead of PC-RoPE; motion prompts; and optical-flow
rectification at inference instead of rollout-aware training. Width and depth use the names of
``WorldModelConfig`` (``planner_*``, ``renderer_*``: here the next-scale transformer), so the two
families compare at the same size (:func:`sampo_config_like`).
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields

from sampo.core.config import ConfigError
from sampo.engine.config import TrainConfig

FAMILIES = ("sampo++", "sampo")
FLOW_METHODS = ("dis", "farneback")


@dataclass
class SampoConfig:
    family: str = "sampo"
    # ---- latent space (given by the VQ tokenizer)
    scales: list[int] = field(default_factory=lambda: [1, 2, 4, 8])
    latent_channels: int = 8
    codebook_size: int = 512
    # ---- actions
    action_dim: int = 2
    action_conditioned: bool = True
    # ---- temporal transformer: one state h_{t+1} for every scale (``planner=single``)
    planner_dim: int = 128
    planner_depth: int = 3
    planner_heads: int = 4
    max_history: int = 8
    planner_grid: int = 4
    # ---- next-scale transformer (block-causal over the scales of the next frame)
    renderer_dim: int = 128
    renderer_depth: int = 3
    renderer_heads: int = 4
    renderer_history: int = 1  # previous frames whose tokens every token of z_{t+1} attends to
    mlp_ratio: float = 2.0
    rope_time_base: float = 100.0
    rope_scale_base: float = 10.0
    rope_grid_base: float = 100.0
    # ---- motion prompts: point trajectories over the context frames (classical optical flow)
    motion_prompts: bool = True
    motion_points: int = 16  # trajectories kept (the largest motions of a motion_grid^2 grid)
    motion_grid: int = 16
    motion_flow: str = "dis"  # dis | farneback (OpenCV)
    # ---- Pool_s of eq. (7), the same operator the metrics use
    pool_side: int = 2
    # ---- sampling
    sample_temperature: float = 1.0  # 0: argmax tokens (deterministic)
    top_k: int = 0  # sample among the k most likely codes (0: all)
    inference_dtype: str = "auto"
    # ---- optional optical-flow rectification (sampo.world.rectification)
    rectification: bool = False
    rectification_strength: float = 1.0  # lambda >= 0 of the logit bias
    rectification_flow: str = "dis"
    # ---- objective
    label_smoothing: float = 0.0

    # ------------------------------------------------------------ what the evaluation reads
    @property
    def num_scales(self) -> int:
        return len(self.scales)

    @property
    def tokens_per_frame(self) -> int:
        return sum(s * s for s in self.scales)

    @property
    def uses_acvf(self) -> bool:
        return False  # no control residual: No-op Res. is null for SAMPO

    @property
    def proprio_dim(self) -> int:
        return 0  # no proprioception head (nor reward / success heads)

    @property
    def action_mode(self) -> str:
        return "adaln"

    @property
    def planner(self) -> str:
        return "single"

    @property
    def rope(self) -> str:
        return "scale_index"

    def validate(self) -> None:
        def need(ok: bool, key: str, msg: str) -> None:
            if not ok:
                raise ConfigError(f"model.{key}: {msg}")

        need(self.family == "sampo", "family", f"must be 'sampo' here, got {self.family!r}")
        sides = list(self.scales)
        need(bool(sides) and all(s > 0 for s in sides), "scales", f"bad sides {sides}")
        need(all(a < b for a, b in zip(sides, sides[1:])), "scales", "must increase strictly")
        need(self.latent_channels > 0, "latent_channels", "must be > 0")
        need(self.codebook_size >= 2, "codebook_size", "must be >= 2")
        need(self.action_dim > 0, "action_dim", "must be > 0 (use action_conditioned=false)")
        for w in ("planner", "renderer"):
            dim, heads = getattr(self, f"{w}_dim"), getattr(self, f"{w}_heads")
            need(dim % heads == 0, f"{w}_dim", f"{dim} must be divisible by {w}_heads={heads}")
            need((dim // heads) >= 8 and (dim // heads) % 2 == 0, f"{w}_heads",
                 "head width must be even and >= 8 (rotary coordinates)")  # fmt: skip
        for key in ("planner_depth", "renderer_depth", "max_history", "renderer_history"):
            need(getattr(self, key) >= 1, key, "must be >= 1")
        grid = self.planner_grid
        for side in sides:
            ok = side <= grid or side % grid == 0
            need(
                ok,
                "planner_grid",
                f"scale side {side} must be <= planner_grid={grid} or a multiple",
            )
        need(self.motion_points >= 1, "motion_points", "must be >= 1")
        need(
            self.motion_grid**2 >= self.motion_points,
            "motion_grid",
            f"a {self.motion_grid}^2 grid has fewer than motion_points={self.motion_points}",
        )
        for key in ("motion_flow", "rectification_flow"):
            need(getattr(self, key) in FLOW_METHODS, key, f"must be one of {FLOW_METHODS}")
        need(self.inference_dtype in ("auto", "float32", "bfloat16"), "inference_dtype",
             "must be auto | float32 | bfloat16")  # fmt: skip
        need(self.sample_temperature >= 0, "sample_temperature", "must be >= 0")
        need(self.top_k >= 0, "top_k", "must be >= 0")
        need(self.rectification_strength >= 0, "rectification_strength", "must be >= 0")
        need(0 <= self.label_smoothing < 1, "label_smoothing", "must be in [0, 1)")
        for s, side in enumerate(sides):
            k = min(self.pool_side, side)
            ok = self.latent_channels * k * k <= self.planner_dim
            need(ok, "pool_side", f"Pool_s of scale {s} exceeds planner_dim; lower pool_side")


@dataclass
class SampoDataConfig:
    """Windows of ``context + horizon`` frames; the loss covers the ``horizon`` frames after the
    context (the motion prompt is computed from the context frames, so it may not see them)."""

    context: int = 2
    horizon: int = 6
    stride: int = 1
    split: str = "train"
    eval_split: str = "val"
    eval_clips: int = 32  # held-out clips of the periodic one-step / CF Acc check (0: off)
    sample_clips: int = 2
    cf_chunk: int = 1


@dataclass
class SampoTrainConfig:
    model: SampoConfig = field(default_factory=SampoConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    data: SampoDataConfig = field(default_factory=SampoDataConfig)

    def validate(self) -> None:
        self.model.validate()
        self.train.validate()
        if self.data.context < 1 or self.data.horizon < 1:
            raise ConfigError("data.context and data.horizon must be >= 1")


SECTIONS = ("model", "train", "data")
MODEL_KEYS = tuple(f.name for f in fields(SampoConfig))


def sampo_config_like(world_cfg, **overrides) -> SampoConfig:
    """A SAMPO config at the width and depth of a SAMPO++ ``WorldModelConfig`` (and its latent
    geometry, actions and sampling temperature): every key the two configs share."""
    skip = ("family", "rectification", "rectification_strength", "rectification_flow")
    shared = {
        k: getattr(world_cfg, k) for k in MODEL_KEYS if k not in skip and hasattr(world_cfg, k)
    }
    shared = {k: list(v) if isinstance(v, list) else v for k, v in shared.items()}
    shared.update(overrides)
    cfg = SampoConfig(**shared)
    cfg.validate()
    return cfg
