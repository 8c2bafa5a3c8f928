"""``report.md``, the evaluation report for people (:mod:`sampo.evaluation.report` writes it):
the metrics table (mean ± std over seeds), per-scale diagnostics, the drift over the horizon,
figures, counts, notes and the definitions used.
"""

from __future__ import annotations

from typing import Any

from sampo.evaluation.report_definitions import DESCRIPTIONS, EXTRA_SCALARS, METRIC_KEYS, PUSHT_KEYS


def _fmt(value: float | None, sd: float | None = None) -> str:
    if value is None:
        return "—"
    digits = 2 if abs(value) >= 10 else 4 if abs(value) < 1 else 3
    text = f"{value:.{digits}f}"
    return text if sd is None else f"{text} ± {sd:.{digits}f}"


def _per_scale_table(metrics: dict[str, Any]) -> list[str]:
    scales = (metrics.get("model") or {}).get("scales") or []
    cols = [
        (k, DESCRIPTIONS.get(k.replace("_per_scale", ""), (k,))[0])
        for k in (
            "aa_cos_per_scale",
            "action_gain_per_scale",
            "action_energy_per_scale",
            "noop_res_per_scale",
        )
        if metrics.get(k)
    ]
    if not cols:
        return []
    n = len(metrics[cols[0][0]])
    names = [f"{s}x{s}" for s in scales] if len(scales) == n else [str(i) for i in range(n)]
    lines = ["| scale | " + " | ".join(c[1] for c in cols) + " |", "|---|" + "---|" * len(cols)]
    for i, name in enumerate(names):
        row = []
        for key, _ in cols:
            v, sd = metrics[key][i], (metrics["std"].get(key) or [None] * n)[i]
            row.append(_fmt(v, sd))
        lines.append(f"| {name} | " + " | ".join(row) + " |")
    return lines


def _describe_model(m: dict[str, Any]) -> str:
    if not m:
        return "?"
    action = m.get("action_mode") if m.get("action_conditioned") else "action-free"
    return (
        f"{action} action pathway, {m.get('planner')} planner, rope {m.get('rope')}, scales "
        f"{m.get('scales')}, {m.get('ode_solver')} x {m.get('ode_steps')} ODE steps, "
        f"{m.get('parameters', 0):,} parameters"
    )


def render_markdown(metrics: dict[str, Any], files: list[str]) -> str:
    """``report.md``: the metrics table (mean ± std over seeds), per-scale diagnostics, notes,
    figures and the definitions used."""
    proto = metrics.get("protocol") or {}
    seeds = metrics.get("seeds", [])
    lines = [
        f"# sampo evaluation: {proto.get('name', '?')}",
        "",
        f"- checkpoint: `{metrics.get('checkpoint')}`",
        f"- data: `{metrics.get('data')}` (split `{proto.get('split')}`), latents: "
        f"{metrics.get('latents')}",
        f"- protocol: {proto.get('context')} -> {proto.get('horizon')} frames, "
        f"{proto.get('num_videos')} videos x {proto.get('samples')} samples "
        f"({proto.get('reduce')}), LPIPS-{proto.get('lpips_net', 'alex')}, FVD on "
        f"{proto.get('fvd_samples') or proto.get('samples')} sample(s) per clip, "
        f"{proto.get('note', '')}",
        f"- seeds: {', '.join(map(str, seeds))}"
        + (" (mean ± std over seeds)" if len(seeds) > 1 else ""),
        f"- model: {_describe_model(metrics.get('model') or {})}",
        "",
        "| metric | value | better | definition |",
        "|---|---|---|---|",
    ]
    std = metrics.get("std") or {}
    notes = metrics.get("notes") or {}
    rows = [*METRIC_KEYS, *EXTRA_SCALARS]
    if all(metrics.get(k) is None for k in PUSHT_KEYS) and str(
        notes.get(PUSHT_KEYS[0], "")
    ).startswith("not PushT"):
        rows = [k for k in rows if k not in PUSHT_KEYS]  # no agent or block in this data
    for key in rows:
        name, unit, better, what = DESCRIPTIONS[key]
        value = _fmt(metrics.get(key), std.get(key))
        if metrics.get(key) is not None and unit:
            value += f" {unit}"
        if metrics.get(key) is None and key in metrics.get("notes", {}):
            value += f" ({metrics['notes'][key]})"
        lines.append(f"| {name} | {value} | {better} | {what} |")
    per_scale = _per_scale_table(metrics)
    if per_scale:
        lines += ["", "## Per scale (coarsest first)", "", *per_scale]
    curve = metrics.get("drift_curve")
    if curve:
        marks = sorted({0, len(curve) // 4, len(curve) // 2, len(curve) - 1})
        lines += [
            "",
            "## Drift over the horizon",
            "",
            ", ".join(f"k={i + 1}: {curve[i]:.4f}" for i in marks),
        ]
    pictures = [
        ("drift.png", "Latent drift against the rollout step"),
        ("action_energy.png", "Per-scale action energy E_s(a)"),
        ("rollout_strip.png", "Ground truth (upper row) vs prediction (lower row), per clip"),
        ("counterfactual.png", "Same history, three action chunks (paper Fig. 5)"),
    ]
    shown = [(f, t) for f, t in pictures if f in files]
    videos = [f for f in files if f.startswith("rollout_grid")]
    if shown or videos:
        lines += ["", "## Figures", ""]
        for f, title in shown:
            lines += [f"**{title}**", "", f"![{title}]({f})", ""]
        for v in videos:
            lines += [f"Video: [{v}]({v}) (left: ground truth, right: prediction)", ""]
    counts = metrics.get("counts") or {}
    if counts:
        lines += ["", "## Counts", "", ", ".join(f"{k}: {v}" for k, v in counts.items())]
    if notes:
        lines += ["", "## Notes", ""] + [f"- **{k}**: {v}" for k, v in notes.items()]
    lines += ["", "## Definitions", ""]
    lines += [f"- **{k}**: {v}" for k, v in (metrics.get("definitions") or {}).items()]
    timing = metrics.get("timing")
    if timing:
        lines += ["", f"Evaluation time: {timing}"]
    return "\n".join(lines) + "\n"
