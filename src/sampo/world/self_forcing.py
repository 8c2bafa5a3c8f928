"""The self-forcing schedule of Sec. III-E as a pure function of the optimiser step.

* Rollout-aware training (Sec. III-E): scheduled self-forcing. ``p_roll(step)`` is the
  probability of replacing a ground-truth history latent by a stopped-gradient prediction (eq. 22),
  annealed over training; a batch is rollout-aware with a fixed probability
  (``is_rollout_batch``); the truncated horizon ``K(step)`` of the rollout loss (eq. 23) grows
  gradually; ``omega_weights`` gives the weights omega_{k,s}, larger on coarse and middle scales.
  ``enabled=False`` is the teacher-forced ablation: p_roll = 0, no rollout batches.

Every value depends only on (config, step, seed), never on hidden state: a resumed run and every
rank of a distributed run see the same schedule. The tensor operation of eq. 22 that consumes these
values is :func:`sampo.world.losses.mix_history`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from sampo.core.config import ConfigError


@dataclass
class RolloutScheduleConfig:
    """Scheduled self-forcing of Sec. III-E (eq. 22-23). ``enabled=False``: teacher forcing."""

    enabled: bool = False
    start_step: int = 0  # teacher-forced until here; the annealing and the K ramp start here
    p_roll_start: float = 0.0  # p_roll at start_step (eq. 22)
    p_roll_end: float = 0.5  # p_roll once annealed
    anneal_steps: int = 20_000  # steps over which p_roll goes from start to end
    anneal: str = "linear"  # linear | cosine
    rollout_prob: float = 0.25  # fixed probability that a batch is rollout-aware
    k_start: int = 1  # truncated horizon K at start_step (eq. 23)
    k_max: int = 4  # K once ramped
    k_ramp_steps: int = 20_000  # K grows in equal stages from k_start to k_max over these steps
    # omega_{k,s} = omega_scale[s] * omega_horizon_decay ** (k - 1), coarsest scale first;
    # "applied more strongly to coarse and middle scales". One value = the same for every scale.
    omega_scale: list[float] = field(default_factory=lambda: [1.0, 1.0, 0.5, 0.25])
    omega_horizon_decay: float = 1.0
    omega_normalize: bool = True  # divide by K so the loss scale does not jump when K grows

    def validate(self) -> None:
        for name in ("p_roll_start", "p_roll_end", "rollout_prob"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise ConfigError(f"rollout.{name}: must be in [0, 1], got {value}")
        for name in ("start_step", "anneal_steps", "k_ramp_steps"):
            if getattr(self, name) < 0:
                raise ConfigError(f"rollout.{name}: must be >= 0, got {getattr(self, name)}")
        if self.anneal not in ("linear", "cosine"):
            raise ConfigError(f"rollout.anneal: must be 'linear' or 'cosine', got {self.anneal!r}")
        if self.k_start < 1:
            raise ConfigError(f"rollout.k_start: must be >= 1, got {self.k_start}")
        if self.k_max < self.k_start:
            raise ConfigError(f"rollout.k_max ({self.k_max}) < rollout.k_start ({self.k_start})")
        if not self.omega_scale or any(w < 0 for w in self.omega_scale):
            raise ConfigError(
                f"rollout.omega_scale: need >= 1 non-negative weight, got {self.omega_scale}"
            )
        if self.omega_horizon_decay <= 0:
            raise ConfigError(
                f"rollout.omega_horizon_decay: must be > 0, got {self.omega_horizon_decay}"
            )


def _progress(step: int, start: int, length: int) -> float:
    if step < start:
        return 0.0
    return 1.0 if length <= 0 else min(1.0, (step - start) / length)


def p_roll(step: int, cfg: RolloutScheduleConfig) -> float:
    """Self-forcing probability p_roll of eq. 22 at ``step``, annealed start -> end."""
    if not cfg.enabled or step < cfg.start_step:
        return 0.0
    x = _progress(step, cfg.start_step, cfg.anneal_steps)
    if cfg.anneal == "cosine":
        x = 0.5 * (1.0 - math.cos(math.pi * x))
    return cfg.p_roll_start + (cfg.p_roll_end - cfg.p_roll_start) * x


def rollout_horizon(step: int, cfg: RolloutScheduleConfig) -> int:
    """Truncated rollout horizon K of eq. 23 at ``step`` (0 when disabled or before start_step)."""
    if not cfg.enabled or step < cfg.start_step:
        return 0
    stages = cfg.k_max - cfg.k_start + 1
    x = _progress(step, cfg.start_step, cfg.k_ramp_steps)
    return min(cfg.k_max, cfg.k_start + int(math.floor(x * stages)))


def is_rollout_batch(step: int, cfg: RolloutScheduleConfig, seed: int) -> bool:
    """Whether the batch of ``step`` is rollout-aware: a Bernoulli(rollout_prob) draw that is a
    pure function of (seed, step), so every rank and every resumed run draws the same."""
    if rollout_horizon(step, cfg) == 0 or cfg.rollout_prob <= 0.0:
        return False
    u = np.random.default_rng([seed & 0xFFFFFFFF, step, 0x5A3B0]).random()
    return bool(u < cfg.rollout_prob)


def omega_weights(
    horizon: int, cfg: RolloutScheduleConfig, num_scales: int | None = None
) -> tuple[tuple[float, ...], ...]:
    """Loss weights omega_{k,s} of eq. 23 as a (K, S) nested tuple, k = 1..K, s coarsest first.

    ``num_scales`` checks (or, for a single configured weight, sets) the number of scales S.
    """
    per_scale = list(cfg.omega_scale)
    if num_scales is not None:
        if len(per_scale) == 1:
            per_scale = per_scale * num_scales
        elif len(per_scale) != num_scales:
            raise ConfigError(
                f"rollout.omega_scale: {len(per_scale)} weights for a model of {num_scales} "
                f"scales (give {num_scales}, coarsest first, or one for all)"
            )
    norm = float(horizon) if cfg.omega_normalize and horizon > 0 else 1.0
    return tuple(
        tuple(w * cfg.omega_horizon_decay ** (k - 1) / norm for w in per_scale)
        for k in range(1, horizon + 1)
    )


@dataclass(frozen=True)
class RolloutState:
    """The self-forcing values the loss function receives for one step."""

    enabled: bool
    p_roll: float  # eq. 22: P(history latent r is replaced by sg(z_hat_r))
    rollout_batch: bool  # this step applies the rollout loss L_roll (eq. 23)
    horizon: int  # scheduled truncated horizon K (reported even when not a rollout batch)
    omega: tuple[tuple[float, ...], ...]  # (K, S) weights omega_{k,s}

    def as_log(self) -> dict[str, float]:
        return {
            "p_roll": self.p_roll,
            "K": float(self.horizon),
            "rollout_frac": float(self.rollout_batch),
        }


def rollout_state(step: int, cfg: RolloutScheduleConfig, seed: int) -> RolloutState:
    """All schedule values of Sec. III-E at ``step``."""
    horizon = rollout_horizon(step, cfg)
    return RolloutState(
        enabled=cfg.enabled,
        p_roll=p_roll(step, cfg),
        rollout_batch=is_rollout_batch(step, cfg, seed),
        horizon=horizon,
        omega=omega_weights(horizon, cfg),
    )
