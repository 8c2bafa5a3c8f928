"""No-op Res. of equation (32) on near-null steps whose action is not exactly a_∅.

At each step the velocity field of the first predicted frame is read along the ODE path sampled
under the step's own action (:func:`~sampo.evaluation.probes.flow_probe`): the control effect is
the whole network's ``v(x_tau, tau, a) - v(x_tau, tau, a_∅)`` and the drift ``v(x_tau, tau,
a_∅)``, so the drift cannot depend on the action and passive models are measured the same way.

The probe runs in float32 unless ``--dtype`` asks otherwise: the control effect at a near-null
action is a few parts in a thousand of the drift, the size of bf16's rounding of the two
velocities (the quickstart model of 2026-12-25 read 0.076 % in float32 and 0.195 % under bf16
autocast; docs/speed.md), so under bf16 the figure would measure the rounding.

Steps whose action is exactly a_∅ (ā = 0) are left out and counted: there the control effect is
zero by construction (ACVF's residual vanishes at ā = 0, and v(a) - v(a_∅) is zero for any
model), so including them measures the construction, not the calibration. Their share of the
near-null steps is stated in the counts, the notes and ``noop_exact_zero_share``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sampo.evaluation.context import EvalContext, mean_per_scale, stage_seed
from sampo.evaluation.probes import NO_VELOCITY, flow_probe, has_velocity_field


@dataclass
class NoopMetrics:
    noop_res: float | None = None  # %
    noop_res_per_scale: list[float] | None = None


def noop_metrics(ctx: EvalContext, seed: int) -> NoopMetrics:
    """No-op Res. (eq. 32) in percent on up to ``cf_clips`` near-null non-zero steps."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    out = NoopMetrics()
    if not model.cfg.action_conditioned:
        ctx.note("noop_res", "the model is action-free")
        return out
    if not has_velocity_field(model):
        ctx.note("noop_res", NO_VELOCITY + ", hence no control effect v(a) - v(a_∅)")
        return out
    if not data.has_noop:
        ctx.note("noop_res", "the dataset has no no-op action a_∅ (noop_action is null)")
        return out
    near_null = len(data.noop_points(p.context, None))
    exact = len(data.noop_points(p.context, None, exact=True))
    ctx.counts["noop_near_null_steps"] = near_null
    ctx.counts["noop_exact_zero_steps"] = exact
    points = data.noop_points(p.context, p.cf_clips, exact=False)
    ctx.counts["noop_steps"] = len(points)
    if not near_null:
        ctx.note("noop_res", f"no near-null step in split {p.split!r}")
        return out
    share = f"{exact} of {near_null} near-null steps ({100.0 * exact / near_null:.1f} %)"
    if not points:
        ctx.note(
            "noop_res",
            f"all {share} have exactly a_∅, where the control effect is 0 by construction; "
            "No-op Res. is measured on near-null non-zero steps only",
        )
        return out
    dtype = o.dtype or "float32"  # not the model's inference dtype: see the module docstring
    ctx.note(
        "noop_res",
        f"on {len(points)} near-null non-zero steps, read in {dtype}; {share} have exactly a_∅ "
        "and are left out (their control effect is 0 by construction)",
    )
    anchors = data.anchors(points, p.context, 1)
    ratio = torch.cat(
        [
            flow_probe(model, b, stage_seed(seed, 4, j), dtype).noop_residual
            for j, b in ctx.batches(anchors)
        ]
    )
    out.noop_res = float(ratio.double().mean())
    out.noop_res_per_scale = mean_per_scale(ratio)
    return out


def exact_zero_share(counts: dict[str, int]) -> float | None:
    """The share of near-null steps whose action is exactly a_∅ (None when there are none)."""
    n = counts.get("noop_near_null_steps")
    return None if not n else counts.get("noop_exact_zero_steps", 0) / n
