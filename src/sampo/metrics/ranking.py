"""Does the learned simulator rank policies as the real one does? (paper Table VI, Fig. 6)

Given one score per policy measured in the real simulator and inside the world model:

- :func:`spearman`: Spearman's rho, the Pearson correlation of the two rankings (average ranks
  for ties);
- :func:`kendall`: Kendall's tau-b, ``(concordant - discordant) / sqrt((n0 - n1) (n0 - n2))``
  over the pairs of policies, which counts a tie in one list and not in the other as neither and
  shrinks the denominator accordingly;
- :func:`ranking_agreement`: both, with ``|real - imagined|`` per policy and its mean and max;
- :func:`spearman_interval` (ours): how much rho moves with the episodes drawn, a paired
  bootstrap over episodes (every policy runs from the same initial states, so episode i of
  every policy, real and imagined, is resampled together).

A correlation of a constant list is undefined: NaN (the JSON writers turn it into null).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np


def _pair(real: Sequence[float], imagined: Sequence[float]) -> tuple[np.ndarray, np.ndarray]:
    x, y = np.asarray(real, dtype=np.float64), np.asarray(imagined, dtype=np.float64)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(f"ranking: need two score lists of one length, got {x.shape} {y.shape}")
    if x.size < 2:
        raise ValueError(f"ranking: need at least 2 policies, got {x.size}")
    if not (np.isfinite(x).all() and np.isfinite(y).all()):
        raise ValueError("ranking: scores hold NaN or inf")
    return x, y


def average_ranks(x: Sequence[float]) -> np.ndarray:
    """Ranks 1..n, tied values sharing the mean of their ranks."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, kind="stable")
    ranks = np.empty(x.size)
    ranks[order] = np.arange(1, x.size + 1)
    for v in np.unique(x):
        tie = x == v
        ranks[tie] = ranks[tie].mean()
    return ranks


def spearman(real: Sequence[float], imagined: Sequence[float]) -> float:
    x, y = _pair(real, imagined)
    rx, ry = average_ranks(x) - (x.size + 1) / 2, average_ranks(y) - (y.size + 1) / 2
    den = np.sqrt((rx**2).sum() * (ry**2).sum())
    return float((rx * ry).sum() / den) if den > 0 else float("nan")


def kendall(real: Sequence[float], imagined: Sequence[float]) -> float:
    x, y = _pair(real, imagined)
    i, j = np.triu_indices(x.size, k=1)
    sx, sy = np.sign(x[i] - x[j]), np.sign(y[i] - y[j])
    den = np.sqrt(float((sx != 0).sum()) * float((sy != 0).sum()))
    return float((sx * sy).sum() / den) if den > 0 else float("nan")


def ranking_agreement(
    names: Sequence[str], real: Sequence[float], imagined: Sequence[float], scale: float = 100.0
) -> dict:
    """Spearman, Kendall and the per-policy ``|real - imagined| * scale`` (e.g. coverage points
    for ``scale=100``) with their mean and max."""
    x, y = _pair(real, imagined)
    if len(names) != x.size:
        raise ValueError(f"ranking: {len(names)} names for {x.size} scores")
    delta = np.abs(x - y) * scale
    return {
        "spearman": spearman(x, y),
        "kendall": kendall(x, y),
        "mean_abs_delta": float(delta.mean()),
        "max_abs_delta": float(delta.max()),
        "abs_delta": {n: float(d) for n, d in zip(names, delta)},
    }


def spearman_interval(real: np.ndarray, imagined: np.ndarray, level: float = 0.9,
                      draws: int = 2000, seed: int = 0) -> dict:  # fmt: skip
    """The bootstrap interval of Spearman's rho over episodes (module doc).

    ``real``, ``imagined``: (policies, episodes) per-episode scores, episode i of every policy
    from the same initial state. Each draw resamples the episode indices with replacement, takes
    each policy's mean over them on both sides and ranks; draws where either side's means all tie
    (rho undefined) are left out and counted. Returns ``low`` and ``high`` (the central ``level``
    interval), ``level``, ``draws`` and ``undefined``; low / high are NaN when no draw is defined.
    """
    x, y = np.asarray(real, np.float64), np.asarray(imagined, np.float64)
    if x.ndim != 2 or x.shape != y.shape or x.shape[0] < 2 or x.shape[1] < 1:
        raise ValueError(
            f"ranking: need two (policies >= 2, episodes) arrays, got {x.shape} {y.shape}"
        )
    if not (0.0 < level < 1.0) or draws < 1:
        raise ValueError(f"ranking: level must be in (0, 1) and draws >= 1, got {level}, {draws}")
    rng = np.random.default_rng(seed)
    n = x.shape[1]
    rhos = []
    for _ in range(draws):
        idx = rng.integers(0, n, n)
        r = spearman(x[:, idx].mean(1), y[:, idx].mean(1))
        if np.isfinite(r):
            rhos.append(r)
    lo, hi = (np.quantile(rhos, [(1 - level) / 2, (1 + level) / 2]) if rhos
              else (float("nan"), float("nan")))  # fmt: skip
    return {"low": float(lo), "high": float(hi), "level": level, "draws": draws,
            "undefined": draws - len(rhos)}  # fmt: skip
