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


def mean_coverage_at(episodes: Sequence[dict[str, Any]], side: str, k: int) -> float:
    """The mean over ``episodes`` (``sampo simulate`` part records) of one side's coverage at k."""
    vals = [coverage_at(e[side]["coverage"], e[side].get("initial_coverage", 0.0), k)
            for e in episodes]  # fmt: skip
    return float(np.mean(vals))


def episode_scores(recs: dict[str, dict[str, Any]], side: str, k: int | None = None) -> np.ndarray:
    """(policies, episodes): each episode's coverage after ``k`` steps (None: its final one)."""
    return np.array([
        [e[side]["final_coverage"] if k is None
         else coverage_at(e[side]["coverage"], e[side].get("initial_coverage", 0.0), k)
         for e in r["episodes"]]
        for r in recs.values()
    ])  # fmt: skip


def _interval(recs: dict[str, dict[str, Any]], k: int | None) -> dict[str, Any]:
    iv = spearman_interval(episode_scores(recs, "real", k), episode_scores(recs, "imagined", k))
    return {key: iv[key] for key in ("low", "high", "level", "undefined")}


def final_interval(recs: dict[str, dict[str, Any]]) -> dict[str, Any]:
    """The bootstrap interval of the final-coverage ranking's rho (module doc)."""
    return _interval(recs, None)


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
        real = [mean_coverage_at(recs[n]["episodes"], "real", k) for n in names]
        imag = [mean_coverage_at(recs[n]["episodes"], "imagined", k) for n in names]
        agree = ranking_agreement(names, real, imag)
        rows.append({
            "steps": k,
            "spearman": agree["spearman"],
            "kendall": agree["kendall"],
            "mean_abs_delta": agree["mean_abs_delta"],
            "max_abs_delta": agree["max_abs_delta"],
            "spearman_interval": _interval(recs, k),
            "real": {n: round(v, 4) for n, v in zip(names, real)},
            "imagined": {n: round(v, 4) for n, v in zip(names, imag)},
        })  # fmt: skip
    return rows


def _fmt(x, digits: int) -> str:
    return "n/a" if x is None or not np.isfinite(x) else f"{x:.{digits}f}"


def interval_text(iv: dict[str, Any] | None) -> str:
    """``low to high``, or ``n/a`` where no bootstrap draw had a defined rho."""
    if not iv or iv["low"] is None or not np.isfinite(iv["low"]):
        return "n/a"
    return f"{_fmt(iv['low'], 2)} to {_fmt(iv['high'], 2)}"


def _rho_text(r: dict[str, Any]) -> str:
    if r["spearman"] is None or not np.isfinite(r["spearman"]):
        return "n/a"
    return f"{r['spearman']:.3f} ({interval_text(r['spearman_interval'])})"


def markdown(rows: list[dict[str, Any]] | None) -> list[str]:
    """Lines of the by-horizon table for ``ranking.md``."""
    if rows is None:
        return ["By horizon: n/a (the cached parts of this run hold no coverage traces; rerun "
                "into a new OUT to get them).", ""]  # fmt: skip
    lines = [
        "Ranking by the coverage after k steps (the same episodes; module "
        "`sampo.evaluation.ranking_horizon`):",
        "",
        "| k | Spearman (90 % bootstrap) | Kendall | mean abs delta | max abs delta "
        "| real coverage, lowest - highest |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        real = list(r["real"].values())
        lines.append(
            f"| {r['steps']} | {_rho_text(r)} "
            f"| {_fmt(r['kendall'], 3)} "
            f"| {_fmt(r['mean_abs_delta'], 1)} | {_fmt(r['max_abs_delta'], 1)} "
            f"| {min(real):.3f} - {max(real):.3f} |"
        )
    return lines + [""]


def plot(rows: list[dict[str, Any]], path):
    """Spearman / Kendall and the mean |delta| against the horizon."""
    from sampo.evaluation.figures import _pyplot, _save

    plt = _pyplot()
    fig, (a, b) = plt.subplots(1, 2, figsize=(8.4, 3.4))
    ks = [r["steps"] for r in rows]
    num = lambda key: [np.nan if r[key] is None else r[key] for r in rows]  # noqa: E731
    a.plot(ks, num("spearman"), "o-", label="Spearman rho")
    a.plot(ks, num("kendall"), "s--", label="Kendall tau")
    a.axhline(0.0, color="k", lw=0.6, alpha=0.5)
    a.set_ylim(-1.05, 1.05)
    a.set_xlabel("horizon k (steps)")
    a.set_ylabel("agreement with the real ranking")
    a.legend(fontsize=8)
    a.grid(alpha=0.3)
    b.plot(ks, num("mean_abs_delta"), "o-", label="mean")
    b.plot(ks, num("max_abs_delta"), "s--", label="max")
    b.set_xlabel("horizon k (steps)")
    b.set_ylabel("|real - imagined| coverage (points)")
    b.legend(fontsize=8)
    b.grid(alpha=0.3)
    fig.tight_layout()
    return _save(fig, path)
