"""The records and outputs of ``sampo simulate`` (:mod:`sampo.evaluation.policy_ranking`):

- :class:`Run`, one episode's record (real or imagined), and :func:`summarize` over episodes;

- ``OUT/ranking.json``: ``spearman``, ``kendall``, ``mean_abs_delta``, ``max_abs_delta`` (final
  coverage, in coverage points), ``policies``: name -> ``{real, imagined}`` summaries (final
  coverage mean / std, success rate, return, steps, per-episode final coverage), the same
  agreement on success rates under ``success``, the settings, ``imagined_score`` (``reward`` or
  ``detector``: where the imagined coverage came from; with ``detector`` each policy has
  ``block_not_found``, the imagined episodes whose last frame lost the block) and ``notes``
  (why a null field is null); NaN (an undefined correlation, e.g. every real score tied) is
  written as null; ``spearman_interval``: the 90 % paired bootstrap interval of rho over
  episodes; ``by_horizon``: the same agreement on the coverage after k steps for
  several k (:mod:`sampo.evaluation.ranking_horizon`; null for parts cached without traces);
- ``OUT/ranking.md``: the tables, naming the imagined score;
- ``OUT/ranking_scatter.png``: imagined against real final coverage, one point per policy;
- ``OUT/ranking_horizon.png``: Spearman / Kendall and |delta| against the horizon k;
- ``OUT/videos/<policy>_<i>.mp4``: the real episode (left) beside the imagined one (right) from
  the same context frames (Fig. 6), upscaled 4x (nearest) for viewing.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from sampo.core.io import atomic_write_json, atomic_write_text
from sampo.core.media import save_video

VIDEO_ZOOM = 4


@dataclass
class Run:
    """One episode's record (real or imagined)."""

    final_coverage: float
    success: bool
    ret: float | None  # None: no reward head inside the model
    steps: int
    frames: np.ndarray | None = None  # (Tc + steps, H, W, 3) from the first context frame
    block_found: bool | None = None  # detector score: the block found in the last frame
    coverage: np.ndarray | None = None  # (steps,) the coverage after each step
    initial_coverage: float = 0.0  # before the first step (the real simulator's)

    def scalars(self) -> dict[str, Any]:
        out = {"final_coverage": self.final_coverage, "success": self.success,
               "return": self.ret, "steps": self.steps}  # fmt: skip
        if self.block_found is not None:
            out["block_found"] = self.block_found
        if self.coverage is not None:
            out["coverage"] = [round(float(c), 6) for c in self.coverage]
            out["initial_coverage"] = round(float(self.initial_coverage), 6)
        return out


def summarize(runs: list[Run]) -> dict[str, Any]:
    fc = np.array([r.final_coverage for r in runs])
    rets = [r.ret for r in runs]
    out = {
        "final_coverage": float(fc.mean()),
        "final_coverage_std": float(fc.std()),
        "success": float(np.mean([r.success for r in runs])),
        "return": None if None in rets else float(np.mean(rets)),
        "steps": float(np.mean([r.steps for r in runs])),
        "per_episode_final_coverage": [round(float(x), 4) for x in fc],
    }
    if any(r.block_found is not None for r in runs):
        out["block_not_found"] = sum(r.block_found is False for r in runs)
    return out


def _clean(x: Any) -> Any:
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, dict):
        return {k: _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def side_by_side(real: np.ndarray, imagined: np.ndarray, zoom: int = VIDEO_ZOOM) -> np.ndarray:
    """(T, H, W, 3) twice -> (T', H z, (2 W + 2) z, 3); the shorter run holds its last frame."""
    t = max(len(real), len(imagined))
    pad = lambda f: np.concatenate([f, np.repeat(f[-1:], t - len(f), 0)]) if len(f) < t else f  # noqa: E731
    a, b = pad(real), pad(imagined)
    gap = np.zeros((t, a.shape[1], 2, 3), np.uint8)
    both = np.concatenate([a, gap, b], axis=2)
    return both.repeat(zoom, axis=1).repeat(zoom, axis=2)


def write_videos(folder: Path, name: str, real, imagined, count: int, fps: float) -> list[str]:
    paths = []
    for i in range(min(count, len(real))):
        if real[i].frames is None or imagined[i].frames is None:
            continue
        p = save_video(side_by_side(real[i].frames, imagined[i].frames), folder / f"{name}_{i}",
                       fps=fps)  # fmt: skip
        paths.append(str(p))
    return paths


def _fmt(x, digits: int = 3) -> str:
    return (
        "n/a" if x is None or (isinstance(x, float) and not math.isfinite(x)) else f"{x:.{digits}f}"
    )


SCORE_TEXT = {
    "reward": "the reward head's last reward",
    "detector": "gym-pusht's coverage of the block pose the colour detector finds in the last "
    "imagined frame",
}


def markdown(result: dict[str, Any]) -> str:
    s = result["settings"]
    kind = result.get("imagined_score", "reward")
    det = kind == "detector"
    lines = [
        "# Policy ranking: real gym-pusht vs the world model",
        "",
        f"{s['episodes']} episodes per policy from the same initial states, at most {s['steps']} "
        f"steps, chunks of {s['chunk']}, {s['context']} context frames, "
        f"{result['image_size']} px; agent position inside the model from the "
        f"{result['agent_position_inside_model']}. Imagined score: {kind} "
        f"({SCORE_TEXT.get(kind, kind)}).",
        "",
        "| policy | real final coverage | imagined final coverage | abs delta (points) "
        "| real success | imagined success |" + (" block not found |" if det else ""),
        "|---|---|---|---|---|---|" + ("---|" if det else ""),
    ]
    for name, p in result["policies"].items():
        r, m = p["real"], p["imagined"]
        lines.append(
            f"| {name} | {_fmt(r['final_coverage'])} +- {_fmt(r['final_coverage_std'])} "
            f"| {_fmt(m['final_coverage'])} +- {_fmt(m['final_coverage_std'])} "
            f"| {_fmt(p['abs_delta'], 1)} | {_fmt(r['success'], 2)} | {_fmt(m['success'], 2)} |"
            + (f" {p.get('block_not_found')} of {s['episodes']} |" if det else "")
        )
    lines += [
        "",
        f"Spearman rho {_fmt(result['spearman'])} (90 % bootstrap over episodes: "
        f"{interval_text(result.get('spearman_interval'))}), "
        f"Kendall tau {_fmt(result['kendall'])}, "
        f"mean abs delta {_fmt(result['mean_abs_delta'], 1)} points, max "
        f"{_fmt(result['max_abs_delta'], 1)} (final coverage; per episode, paired: "
        f"{_fmt(result['episode_mean_abs_delta'], 1)}). On success rates: Spearman "
        f"{_fmt(result['success']['spearman'])}, mean abs delta "
        f"{_fmt(result['success']['mean_abs_delta'], 1)} points.",
        "",
    ]
    if "by_horizon" in result:
        lines += horizon_markdown(result["by_horizon"])
    for key, why in (result.get("notes") or {}).items():
        lines += [f"{key}: null, {why}.", ""]
    return "\n".join(lines)


def interval_text(iv: dict[str, Any] | None) -> str:
    """``low to high``, or ``n/a`` where no bootstrap draw had a defined rho."""
    if not iv or _fmt(iv["low"]) == "n/a":
        return "n/a"
    return f"{_fmt(iv['low'], 2)} to {_fmt(iv['high'], 2)}"


def _rho_text(r: dict[str, Any]) -> str:
    rho = _fmt(r["spearman"])
    return rho if rho == "n/a" else f"{rho} ({interval_text(r['spearman_interval'])})"


def horizon_markdown(rows: list[dict[str, Any]] | None) -> list[str]:
    """Lines of the by-horizon table (see sampo.evaluation.ranking_horizon) for ``ranking.md``."""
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


def horizon_plot(rows: list[dict[str, Any]], path):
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


def scatter(result: dict[str, Any], path: Path) -> Path:
    from sampo.evaluation.figures import _pyplot, _save

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(4.6, 4.2))
    top = 0.05
    for name, p in result["policies"].items():
        x, y = p["real"]["final_coverage"], p["imagined"]["final_coverage"]
        top = max(top, x, y)
        ax.errorbar(
            x, y, xerr=p["real"]["final_coverage_std"], yerr=p["imagined"]["final_coverage_std"],
            fmt="o", capsize=2, alpha=0.8, label=name,
        )  # fmt: skip
    lim = min(1.0, top * 1.15 + 0.02)
    ax.plot([0, lim], [0, lim], "k--", lw=0.8, alpha=0.5)
    ax.set_xlim(-0.02, lim)
    ax.set_ylim(-0.02, lim)
    ax.set_xlabel("real final coverage")
    ax.set_ylabel("imagined final coverage")
    ax.set_title(f"rho {_fmt(result['spearman'], 2)}, tau {_fmt(result['kendall'], 2)}")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def write_report(out: Path, result: dict[str, Any]) -> None:
    out = Path(out)
    atomic_write_json(out / "ranking.json", _clean(result))
    atomic_write_text(out / "ranking.md", markdown(result))
    scatter(result, out / "ranking_scatter.png")
    if result.get("by_horizon"):
        horizon_plot(result["by_horizon"], out / "ranking_horizon.png")
