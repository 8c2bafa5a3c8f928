"""The evaluation report: ``metrics.json`` for programs, ``report.md`` for people.

``metrics.json`` holds the flat keys ``psnr ssim lpips fvd aa_cos action_gain cf_acc noop_res
drift_100`` (the mean over seeds; ``null`` for a metric that could not be computed, with the
reason under ``notes``), the extras ``action_energy`` and, on PushT, ``agent_gain_1 agent_gain_8
block_gain_1 block_gain_8`` with the shares of moving windows whose predicted object was lost
(``agent_lost_1`` ...) and the same gains under a_∅ (``agent_noop_gain_1`` ...), the per-scale
lists ``aa_cos_per_scale``, ``action_gain_per_scale``, ``action_energy_per_scale``,
``noop_res_per_scale``, ``drift_curve``, the standard deviations over seeds under ``std``, every
seed's values under ``per_seed``, the counts of what was evaluated, ``noop_exact_zero_share``,
the protocol, the checkpoint and the definitions used.
The action gain and the PushT gains are ours (the paper has no such metric). ``drift_curve.json``
holds the curve of every seed. All writes atomic. The keys, descriptions and definitions are
those of :mod:`~sampo.evaluation.report_definitions`; ``report.md`` is rendered by
:mod:`~sampo.evaluation.report_markdown`.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sampo import __version__
from sampo.core.io import atomic_write_json, atomic_write_text
from sampo.evaluation.report_definitions import (
    DEFINITIONS,
    DESCRIPTIONS,
    EXTRA_SCALARS,
    LIST_KEYS,
    METRIC_KEYS,
    PUSHT_KEYS,
)
from sampo.evaluation.report_markdown import render_markdown

__all__ = ["DEFINITIONS", "DESCRIPTIONS", "EXTRA_SCALARS", "LIST_KEYS", "METRIC_KEYS", "PUSHT_KEYS"]
__all__ += ["aggregate", "build_metrics", "render_markdown", "write_report"]


def _finite(x: Any) -> Any:
    """Floats that JSON cannot hold (nan, inf) become None."""
    if isinstance(x, float) and not math.isfinite(x):
        return None
    if isinstance(x, list):
        return [_finite(v) for v in x]
    return x


def aggregate(values: list[Any]) -> tuple[Any, Any]:
    """Mean and sample std over seeds of a scalar or a list (elementwise: an element that is None
    for any seed, e.g. a scale without a valid pair, stays None); None when any seed has None
    (or lists differ in length); std is None for a single seed."""
    if not values or any(v is None for v in values):
        return None, None
    if isinstance(values[0], list):
        if len({len(v) for v in values}) != 1:
            return None, None
        pairs = [aggregate([v[i] for v in values]) for i in range(len(values[0]))]
        std = [sd for _, sd in pairs] if len(values) > 1 else None
        return [m for m, _ in pairs], std
    arr = np.asarray(values, dtype=np.float64)
    return float(arr.mean()), (float(arr.std(ddof=1)) if len(arr) > 1 else None)


def _partly_missing(values: list[Any]) -> bool:
    """True when some seeds have a value (or a list element) that others lack."""
    if values and all(isinstance(v, list) for v in values):
        if len({len(v) for v in values}) != 1:
            return True  # lists of different lengths cannot be averaged
        return any(_partly_missing([v[i] for v in values]) for i in range(len(values[0])))
    present = [v is not None for v in values]
    return any(present) and not all(present)


def build_metrics(
    per_seed: list[dict[str, Any]],
    seeds: list[int],
    notes: dict[str, str],
    counts: dict[str, int],
    **info: Any,
) -> dict[str, Any]:
    """The content of ``metrics.json`` from every seed's metrics."""
    if len(per_seed) != len(seeds):
        raise ValueError(f"{len(per_seed)} seed results for {len(seeds)} seeds")
    notes = dict(notes)
    out: dict[str, Any] = {}
    std: dict[str, Any] = {}
    for key in (*METRIC_KEYS, *EXTRA_SCALARS, *LIST_KEYS):
        vals = [_finite(m.get(key)) for m in per_seed]
        mean, sd = aggregate(vals)
        if _partly_missing(vals):
            notes.setdefault(key, "missing for some seeds: the mean is null where any seed is")
        out[key] = _finite(mean)
        if len(seeds) > 1:
            std[key] = _finite(sd)
    for key in METRIC_KEYS:
        if out[key] is None:
            notes.setdefault(key, "not computed")
    out.update(
        std=std,
        seeds=list(seeds),
        per_seed=[
            {k: _finite(m.get(k)) for k in (*METRIC_KEYS, *EXTRA_SCALARS, *LIST_KEYS)}
            for m in per_seed
        ],
        counts=dict(counts),
        notes=notes,
        definitions=DEFINITIONS,
        sampo_version=__version__,
        **info,
    )
    return out


def write_report(out: Path, metrics: dict[str, Any], files: list[str] | None = None) -> Path:
    """Write ``metrics.json``, ``drift_curve.json`` and ``report.md`` into ``out``."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_json(out / "metrics.json", metrics)
    curves = [m.get("drift_curve") for m in metrics.get("per_seed", [])]
    if any(curves):
        atomic_write_json(
            out / "drift_curve.json",
            {
                "seeds": metrics.get("seeds"),
                "k": list(range(1, len(curves[0] or []) + 1)),
                "curves": curves,
                "mean": metrics.get("drift_curve"),
            },
        )
    atomic_write_text(out / "report.md", render_markdown(metrics, list(files or [])))
    return out
