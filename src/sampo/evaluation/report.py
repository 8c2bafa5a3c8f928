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
holds the curve of every seed. All writes atomic.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np

from sampo import __version__
from sampo.core.io import atomic_write_json, atomic_write_text

METRIC_KEYS = (
    "psnr",
    "ssim",
    "lpips",
    "fvd",
    "aa_cos",
    "action_gain",
    "cf_acc",
    "noop_res",
    "drift_100",
)
PUSHT_KEYS = (
    "agent_gain_1",
    "agent_gain_8",
    "block_gain_1",
    "block_gain_8",
    "agent_lost_1",
    "agent_lost_8",
    "block_lost_1",
    "block_lost_8",
    "agent_noop_gain_1",
    "agent_noop_gain_8",
    "block_noop_gain_1",
    "block_noop_gain_8",
)
EXTRA_SCALARS = ("action_energy", *PUSHT_KEYS)
LIST_KEYS = (
    "aa_cos_per_scale",
    "action_gain_per_scale",
    "action_energy_per_scale",
    "noop_res_per_scale",
    "drift_curve",
)

# name, unit, better, what it is (for the table and the definitions section)
DESCRIPTIONS: dict[str, tuple[str, str, str, str]] = {
    "psnr": ("PSNR", "dB", "↑", "per predicted frame in [0, 1], capped at 100 dB"),
    "ssim": ("SSIM", "", "↑", "per predicted frame, Gaussian 11x11 window"),
    "lpips": ("LPIPS", "", "↓", "per predicted frame"),
    "fvd": ("FVD", "", "↓", "I3D (Kinetics-400) Fréchet distance"),
    "aa_cos": ("AA_cos", "", "↑", "eq. 29, pooled latent displacement cosine"),
    "action_gain": ("Action gain", "", "→ 1", "ours: <Δẑ, Δz> / ‖Δz‖² of AA_cos's pooled motion"),
    "cf_acc": ("CF Acc.", "%", "↑", "eq. 31, factual vs mismatched chunk, ties = 1/2"),
    "noop_res": ("No-op Res.", "%", "↓", "eq. 32, on near-null non-zero steps"),
    "drift_100": ("Drift_100", "", "↓", "eq. 33, pyramid RMS over the rollout"),
    "action_energy": ("E(a)", "", "", "per-scale action energy, mean over scales"),
    "agent_gain_1": ("Agent gain (1 step)", "", "→ 1", "ours: PushT agent displacement gain"),
    "agent_gain_8": ("Agent gain (chunk)", "", "→ 1", "ours: same over gain_chunk steps"),
    "block_gain_1": ("Block gain (1 step)", "", "→ 1", "ours: PushT T-block displacement gain"),
    "block_gain_8": ("Block gain (chunk)", "", "→ 1", "ours: same over gain_chunk steps"),
    "agent_lost_1": ("Agent lost (1 step)", "", "↓", "share of moving windows, agent not found"),
    "agent_lost_8": ("Agent lost (chunk)", "", "↓", "same after gain_chunk steps"),
    "block_lost_1": ("Block lost (1 step)", "", "↓", "share of moving windows, block not found"),
    "block_lost_8": ("Block lost (chunk)", "", "↓", "same after gain_chunk steps"),
    "agent_noop_gain_1": ("Agent gain under a_∅ (1 step)", "", "→ 0.20", "ours: same, a_∅"),
    "agent_noop_gain_8": ("Agent gain under a_∅ (chunk)", "", "→ 0.03", "ours: same, a_∅"),
    "block_noop_gain_1": ("Block gain under a_∅ (1 step)", "", "→ 0.42", "ours: same, a_∅"),
    "block_noop_gain_8": ("Block gain under a_∅ (chunk)", "", "→ 0.06", "ours: same, a_∅"),
}

DEFINITIONS = {
    "latent_distance": "d(a, b) = sqrt(sum_s ||a^s - b^s||^2 / sum_s C H_s W_s): RMS over every "
    "element of the latent pyramid (normalised latents); used by CF Acc (eq. 30) and Drift "
    "(eq. 33)",
    "aa_cos": "mean over (step, scale) with ||Pool_s(z_{t+1}) - Pool_s(z_t)||_2 > aa_min_motion of "
    "cos(Pool_s(z^_{t+1}) - Pool_s(z_t), Pool_s(z_{t+1}) - Pool_s(z_t)); z^_{t+1} sampled from the "
    "real history under the factual action; Pool_s is the model's shared operator of eq. 7",
    "cf_acc": "100 * mean(1[D+ < D-] + 1/2 1[D+ = D-]); D+- = d(z^(a), z) at the last frame of a "
    "cf_chunk-step rollout (or the mean over it, cf_compare) from the same real history, planner "
    "state and sampling noise; ã is a temporally mismatched chunk of the same episode (else of "
    "another), kept only when ||a - ã||_2 > cf_delta_a",
    "action_gain": "ours (the paper has no such metric): mean over the (step, scale) pairs of "
    "AA_cos of <Δẑ, Δz> / ||Δz||^2 with Δẑ = Pool_s(z^_{t+1}) - Pool_s(z_t), Δz = "
    "Pool_s(z_{t+1}) - Pool_s(z_t): 1 = moves as far as reality, 0 = does not move, 0.5 = half "
    "as far; AA_cos gives the direction, the gain the amount",
    "noop_res": "100 * RMS(Delta v^s) / (RMS(v^s(x_tau, tau, a_∅)) + 1e-6) with the control effect "
    "Delta v^s = v^s(x_tau, tau, a) - v^s(x_tau, tau, a_∅) of the whole network (not the ACVF "
    "head's own split, whose drift reads the blocks' control residuals), on near-null steps whose "
    "action is not exactly a_∅ (there the effect is 0 by construction; their share is "
    "noop_exact_zero_share), averaged over scales and the Euler nodes tau_k = k/n of the ODE path "
    "sampled under the step's action",
    "pusht_gains": "ours (PushT only): at gain_clips windows a gain_chunk-step rollout under the "
    "true actions; a colour finder (sampo.data.pusht_detect) reads the agent's and the T block's "
    "centres on the real frames x_t, x_{t+1}, x_{t+K} and on the decoded x^_{t+1}, x^_{t+K} "
    "(start: the tokenizer's reconstruction of x_t); gain = mean of <p^ - p^_t, p - p_t> / "
    "||p - p_t||^2 over windows whose object moved more than gain_min_displacement world units "
    "(of 512); *_lost_k: share of those windows whose predicted object was not found (left out "
    "of the gain); *_noop_gain_k: the same gain of a rollout of the same windows with every "
    "action of the chunk replaced by a_∅ (same history and sampling noise), against the same "
    "real motion: the motion the model makes without the action. The real PushT system scores "
    "0.20 / 0.03 (agent, 1 step / chunk of 8) and 0.42 / 0.06 (block) there, as its agent "
    "follows the PD target with a lag (benchmarks/noop_gain_floor.py, the quickstart's test "
    "episodes); these are the '→' values of the table",
    "action_energy": "E_s(a) = RMS(v^s(x_tau, tau, a) - v^s(x_tau, tau, a_∅)) at the same x_tau, "
    "tau, context and planner state, averaged over the Euler nodes of the sampled path",
    "drift_100": "mean over k = 1..K of d(z^_{t+k}, z_{t+k}) in a self-conditioned rollout with "
    "the true actions from the real context (K = drift_horizon, or less when episodes are shorter)",
    "psnr_ssim_lpips": "on predicted frames only (context excluded), averaged per clip over "
    "frames, reduced over the samples of a clip by `reduce` (mean or best of N), then averaged; "
    "LPIPS v0.1 with the protocol's lpips_net backbone (alex or vgg)",
    "fvd": "fvd_samples samples per clip (null: all samples) against the real clips, context "
    "frames included when fvd_include_context; few videos bias FVD upward: compare only at equal "
    "counts",
    "std": "sample standard deviation (ddof = 1) over seeds",
}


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
