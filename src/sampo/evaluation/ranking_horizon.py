"""How far ahead does the learned simulator rank policies as the real one does? (ours)

``sampo simulate`` scores a policy by its coverage at the end of the episode (Table VI's
analogue). A world model's errors grow with the horizon (Drift_100), so the ranking it gives
can hold over a few chunks and fail over a hundred steps. From the same episodes, this module
ranks the policies by their coverage after ``k`` steps for several ``k``: per policy the mean
over episodes of the real and of the imagined coverage at step ``k``, then Spearman, Kendall and
the mean / max ``|real - imagined|`` in coverage points
(:func:`sampo.metrics.ranking.ranking_agreement`).

- A coverage trace holds the coverage after each executed step (real: gym-pusht's; imagined:
  the same score as the final one, :mod:`sampo.evaluation.imagined_score`, step by step). An
  episode that ended early (success) keeps its last value for the steps after its end.
- The horizons are those of :data:`HORIZONS` up to the run's ``steps``, and ``steps`` itself;
  at ``k = steps`` the figures are the final-coverage ranking's.
- At short horizons the real coverages of several policies can tie (nothing has been pushed
  yet); a ranking of a constant list is undefined (NaN, null in JSON), and near-ties make rho
  noisy: read it beside the real coverages, which the record keeps.
- Parts cached by an older ``sampo simulate`` hold no traces; then the result is None.
- Its table and plot are written by :mod:`sampo.evaluation.ranking_report`.
- Every row, and the final ranking (:func:`final_interval`), carries the 90 % paired bootstrap
  interval of rho over the episodes (:func:`sampo.metrics.ranking.spearman_interval`): with 10
  episodes per policy it tells a model's rho from the draw of its episodes.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from sampo.metrics.ranking import ranking_agreement, spearman_interval

HORIZONS = (5, 10, 25, 50, 75, 100, 150, 200)


def horizons_for(steps: int) -> list[int]:
    """The horizons reported for a run of at most ``steps`` steps (module doc)."""
    return sorted({k for k in HORIZONS if k < steps} | {steps})


def coverage_at(trace: Sequence[float], initial: float, k: int) -> float:
    """The coverage after ``k`` steps of one episode (its last value once it has ended; the
    initial coverage for an episode with no step)."""
    if k < 1:
        raise ValueError(f"ranking horizon: k must be >= 1, got {k}")
    if len(trace) == 0:
        return float(initial)
    return float(trace[min(k, len(trace)) - 1])


def episode_scores(recs: dict[str, dict[str, Any]], side: str, k: int | None = None) -> np.ndarray:
    """(policies, episodes): each episode's coverage after ``k`` steps (None: its final one)."""
    return np.array([
        [e[side]["final_coverage"] if k is None
         else coverage_at(e[side]["coverage"], e[side].get("initial_coverage", 0.0), k)
         for e in r["episodes"]]
        for r in recs.values()
    ])  # fmt: skip


def _interval(real: np.ndarray, imagined: np.ndarray) -> dict[str, Any]:
    iv = spearman_interval(real, imagined)
    return {key: iv[key] for key in ("low", "high", "level", "undefined")}


def final_interval(recs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The bootstrap interval of the final-coverage ranking's rho (module doc)."""
    return _interval(episode_scores(recs, "real"), episode_scores(recs, "imagined"))


def has_traces(recs: dict[str, dict[str, Any]]) -> bool:
    return all(
        "coverage" in e[side] for r in recs.values() for e in r["episodes"]
        for side in ("real", "imagined")
    )  # fmt: skip


def by_horizon(recs: dict[str, dict[str, Any]], steps: int) -> list[dict[str, Any]] | None:
    """The ranking at each horizon (module doc) from the policies' part records
    (name -> record with ``episodes``); None where a record holds no coverage traces."""
    if not has_traces(recs):
        return None
    names = list(recs)
    rows = []
    for k in horizons_for(steps):
        real_eps, imag_eps = episode_scores(recs, "real", k), episode_scores(recs, "imagined", k)
        real, imag = real_eps.mean(axis=1), imag_eps.mean(axis=1)
        agree = ranking_agreement(names, real, imag)
        rows.append({
            "steps": k,
            "spearman": agree["spearman"],
            "kendall": agree["kendall"],
            "mean_abs_delta": agree["mean_abs_delta"],
            "max_abs_delta": agree["max_abs_delta"],
            "spearman_interval": _interval(real_eps, imag_eps),
            "real": {n: round(float(v), 4) for n, v in zip(names, real)},
            "imagined": {n: round(float(v), 4) for n, v in zip(names, imag)},
        })  # fmt: skip
    return rows
