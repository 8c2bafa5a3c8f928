"""World-model-native metrics of paper section IV-D in latent space, at ``cf_clips`` points:
CF Acc (eq. 30-31) from the factual and a mismatched chunk of length ``cf_chunk`` under the same
history, planner state and noise; AA_cos (eq. 29) and the action gain (ours,
:mod:`sampo.metrics.gain`) from the first factual step; E_s(a) along the sampled ODE path.

No-op Res. (eq. 32) has its own near-null steps (:mod:`sampo.evaluation.noop`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sampo.evaluation.context import EvalContext, mean_per_scale, stage_seed
from sampo.evaluation.eval_data import Point
from sampo.evaluation.probes import (
    NO_VELOCITY,
    Anchors,
    counterfactual_probe,
    flow_probe,
    has_velocity_field,
    predict_chunk,
)
from sampo.metrics.gain import action_gain
from sampo.metrics.world import action_alignment, counterfactual_accuracy

# fewer counterfactual pairs or motion steps than this: the metric is noted as a noisy estimate
FEW = 20


@dataclass
class NativeMetrics:
    aa_cos: float | None = None
    cf_acc: float | None = None  # %
    action_energy: float | None = None  # E_s averaged over scales
    action_gain: float | None = None  # ours: <dz_hat, dz> / |dz|^2 of the pooled motion
    aa_cos_per_scale: list[float | None] | None = None
    action_energy_per_scale: list[float] | None = None
    action_gain_per_scale: list[float | None] | None = None


def world_metrics(ctx: EvalContext, seed: int) -> NativeMetrics:
    """AA_cos, the action gain, CF Acc and E_s(a) (section IV-D) in latent space."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    out = NativeMetrics()
    points = data.windows(p.context, p.cf_chunk, p.cf_clips)
    if not points:
        for k in ("aa_cos", "action_gain", "cf_acc"):
            ctx.note(k, f"no point with {p.context} context frames and {p.cf_chunk} after it")
        return out
    anchors = data.anchors(points, p.context, p.cf_chunk)
    first = _counterfactual(ctx, out, anchors, points, seed)
    _alignment_and_gain(ctx, out, anchors, first)
    if not has_velocity_field(model):
        ctx.note("action_energy", NO_VELOCITY + ": E_s(a) is defined on v^s")
        return out
    energy = torch.cat(
        [
            flow_probe(model, b, stage_seed(seed, 3, j), o.dtype).action_energy
            for j, b in ctx.batches(anchors)
        ]
    )
    out.action_energy_per_scale = mean_per_scale(energy)
    out.action_energy = float(energy.double().mean())
    if not model.cfg.action_conditioned:
        ctx.note("action_energy", "the model is action-free: v^s does not take a, E_s = 0")
    return out


def _counterfactual(
    ctx: EvalContext, out: NativeMetrics, anchors: Anchors, points: list[Point], seed: int
) -> list[torch.Tensor]:
    """CF Acc into ``out``; returns the first predicted step under the factual chunk
    ``[(B, C, H_s, W_s)]`` (the same rollout, so AA_cos reads the prediction CF Acc scored)."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    ctx.counts["cf_points"] = len(anchors)
    first: list[list[torch.Tensor]] = []
    if model.cfg.action_conditioned:
        negs = data.mismatched_chunks(points, p.cf_chunk, p.cf_delta_a)
        valid = torch.tensor([n is not None for n in negs])
        # points without a valid pair keep their factual chunk, so that every batch (and hence
        # its sampling noise) is the same as for the factual rollout; they are dropped below
        neg = torch.stack([anchors.actions[i] if n is None else n[0] for i, n in enumerate(negs)])
        d_pos, d_neg = [], []
        start = 0
        for j, b in ctx.batches(anchors):
            sl = slice(start, start + len(b))
            start += len(b)
            cf = counterfactual_probe(
                model, b, neg[sl], stage_seed(seed, 2, j), p.cf_compare, o.dtype
            )
            d_pos.append(cf.d_factual)
            d_neg.append(cf.d_counterfactual)
            first.append([z[:, 0] for z in cf.factual])
        d_pos, d_neg = torch.cat(d_pos), torch.cat(d_neg)
        ctx.counts["cf_pairs"] = int(valid.sum())
        if int((~valid).sum()):
            ctx.note(
                "cf_pairs",
                f"{int((~valid).sum())} of {len(valid)} points had no chunk "
                f"with ||a - ã||_2 > {p.cf_delta_a}; left out of CF Acc",
            )
        out.cf_acc = counterfactual_accuracy(d_pos[valid], d_neg[valid])
        if out.cf_acc is None:
            ctx.note("cf_acc", "no counterfactual pair with distinct actions")
        elif int(valid.sum()) < FEW:
            n = int(valid.sum())
            ctx.note("cf_acc", f"from {n} pair(s) only: one pair moves it by {100 / n:.0f} points")
    else:
        ctx.note("cf_acc", "the model is action-free: there is no action to replace")
        for j, b in ctx.batches(anchors):
            z = predict_chunk(model, b.context, None, None, stage_seed(seed, 2, j), 1, o.dtype)
            first.append([x[:, 0] for x in z])
    return [torch.cat([f[s] for f in first]) for s in range(model.cfg.num_scales)]


def _alignment_and_gain(
    ctx: EvalContext, out: NativeMetrics, anchors: Anchors, pred: list[torch.Tensor]
) -> None:
    """AA_cos (eq. 29) and the action gain on the same pooled motion and the same steps."""
    p, model = ctx.protocol, ctx.model
    dev = next(model.parameters()).device
    current = [z[:, -1].to(dev) for z in anchors.context]
    target = [z[:, 0].to(dev) for z in anchors.future]
    pred = [z.to(dev) for z in pred]
    al = action_alignment(model.pool, current, pred, target, p.aa_min_motion)
    gain = action_gain(model.pool, current, pred, target, p.aa_min_motion)
    out.aa_cos, out.aa_cos_per_scale = al.mean, al.per_scale
    out.action_gain, out.action_gain_per_scale = gain.mean, gain.per_scale
    ctx.counts["aa_pairs"] = al.pairs
    if al.mean is None:
        for k in ("aa_cos", "action_gain"):
            ctx.note(k, f"no step with true pooled motion > {p.aa_min_motion}")
        return
    for k in ("aa_cos", "action_gain"):
        if not model.cfg.action_conditioned:
            ctx.note(k, "the model is action-free: how its predicted motion follows the true "
                     "motion from the context alone, not an action's effect")  # fmt: skip
        elif al.pairs < FEW:
            ctx.note(k, f"from {al.pairs} step(s) only: a noisy estimate")
    if 0 in al.per_scale_pairs:
        empty = [s for s, n in enumerate(al.per_scale_pairs) if n == 0]
        for k in ("aa_cos_per_scale", "action_gain_per_scale"):
            ctx.note(
                k,
                f"no step with true pooled motion > {p.aa_min_motion} at scales {empty} "
                "(0 = coarsest): null there",
            )
