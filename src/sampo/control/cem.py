"""The cross-entropy method over action sequences (the sampling planner of paper section IV-D).

Per iteration, ``samples`` sequences (H, A) are drawn from a diagonal Gaussian around the current
mean, clipped to the action bounds, and scored all at once by the caller's ``score`` function
((N, H, A) -> (N,), higher is better: a batched world-model rollout, or the true simulator one
candidate at a time); the ``elites`` best refit the mean and std. Sample 0 is always the current
mean itself, so a warm-started plan is scored as it is. The best sequence seen over all
iterations is returned (with a deterministic model, it is the best one found).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np


@dataclass
class CEMConfig:
    samples: int = 48
    iterations: int = 3
    elites: int = 6
    init_std: float = 0.2  # std of the first iteration, as a fraction of (high - low)
    min_std: float = 0.01  # floor of the refitted std, same unit
    momentum: float = 0.0  # weight of the previous mean / std in the refit (0: plain CEM)

    def validate(self) -> None:
        if self.samples < 2 or self.iterations < 1:
            raise ValueError(f"CEM: need samples >= 2 and iterations >= 1, got {self}")
        if not 1 <= self.elites <= self.samples:
            raise ValueError(f"CEM: need 1 <= elites <= samples, got {self.elites}")
        if self.init_std <= 0 or self.min_std < 0 or not 0 <= self.momentum < 1:
            raise ValueError(f"CEM: bad std / momentum settings: {self}")


@dataclass
class CEMResult:
    best: np.ndarray  # (H, A) best sequence scored
    best_score: float
    mean: np.ndarray  # (H, A) final mean (for warm starts)
    std: np.ndarray  # (H, A)
    evaluations: int  # sequences scored


def cem(
    score: Callable[[np.ndarray], np.ndarray],
    mean: np.ndarray,
    low: np.ndarray,
    high: np.ndarray,
    rng: np.random.Generator,
    cfg: CEMConfig | None = None,
) -> CEMResult:
    """Maximise ``score`` over sequences shaped like ``mean`` (H, A) within [low, high] per dim."""
    cfg = cfg or CEMConfig()
    cfg.validate()
    mean = np.asarray(mean, dtype=np.float64)
    low = np.broadcast_to(np.asarray(low, dtype=np.float64), mean.shape[-1:])
    high = np.broadcast_to(np.asarray(high, dtype=np.float64), mean.shape[-1:])
    span = high - low
    mean = np.clip(mean, low, high)
    std = np.broadcast_to(cfg.init_std * span, mean.shape).copy()
    best, best_score, n = mean.copy(), -np.inf, 0
    for _ in range(cfg.iterations):
        noise = rng.standard_normal((cfg.samples, *mean.shape))
        noise[0] = 0.0
        cand = np.clip(mean[None] + std[None] * noise, low, high)
        s = np.asarray(score(cand), dtype=np.float64).reshape(-1)
        if s.shape != (cfg.samples,) or not np.all(np.isfinite(s)):
            raise ValueError(f"CEM: score must give {cfg.samples} finite values, got {s.shape}")
        n += cfg.samples
        order = np.argsort(-s)
        if s[order[0]] > best_score:
            best, best_score = cand[order[0]].copy(), float(s[order[0]])
        elite = cand[order[: cfg.elites]]
        m = cfg.momentum
        mean = m * mean + (1 - m) * elite.mean(0)
        std = np.maximum(m * std + (1 - m) * elite.std(0), cfg.min_std * span)
    return CEMResult(best, best_score, mean, std, n)
