"""Drift_100 of equation (33): the latent deviation of a ``drift_horizon``-step self-conditioned
rollout (true actions, real context) of the ``drift_videos`` longest episodes of the split."""

from __future__ import annotations

from dataclasses import dataclass

from sampo.evaluation.context import EvalContext, stage_seed
from sampo.evaluation.probes import predict_chunk
from sampo.metrics.world import drift_curve


@dataclass
class DriftMetrics:
    drift_100: float | None = None  # mean of the curve
    drift_curve: list[float] | None = None  # d(z^_{t+k}, z_{t+k}) for k = 1..K


def drift_metric(ctx: EvalContext, seed: int) -> DriftMetrics:
    """Drift_100 of eq. (33) and its curve, from ``drift_videos`` real contexts."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    need = p.context + p.drift_horizon
    by_len = sorted(data.episodes, key=lambda e: (-data.lengths[e], e))
    long_enough = [e for e in by_len if data.lengths[e] >= need]
    eps = (long_enough or by_len)[: p.drift_videos]
    horizon = min(p.drift_horizon, min(data.lengths[e] for e in eps) - p.context)
    if horizon < 1:
        ctx.note(
            "drift_100",
            f"episodes of split {p.split!r} are too short for a rollout after "
            f"{p.context} context frames",
        )
        return DriftMetrics()
    if horizon < p.drift_horizon:
        ctx.note(
            "drift_100",
            f"the longest episodes have {horizon + p.context} frames: drift "
            f"over {horizon} steps instead of {p.drift_horizon}",
        )
    ctx.counts["drift_videos"], ctx.counts["drift_horizon"] = len(eps), horizon
    anchors = data.anchors([(e, p.context - 1) for e in eps], p.context, horizon)
    pred = predict_chunk(
        model,
        anchors.context,
        anchors.context_actions,
        anchors.actions,
        stage_seed(seed, 5),
        horizon=horizon,
        dtype=o.dtype,
    )
    curve = drift_curve(pred, anchors.future)
    return DriftMetrics(float(curve.mean()), [float(c) for c in curve])
