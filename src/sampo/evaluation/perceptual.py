"""Perceptual metrics of the paper's Tables I-III: PSNR, SSIM, LPIPS and FVD of decoded rollouts
against the real frames.

``num_videos`` windows of ``context + horizon`` frames, ``samples`` rollouts each (Algorithm 2
from the real context, true actions), decoded and scored: PSNR / SSIM / LPIPS on the predicted
frames, reduced over samples by ``reduce`` (mean or best of N), FVD on ``fvd_samples`` samples
per clip (with the real context frames when ``fvd_include_context``).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tqdm import tqdm

from sampo.core.indexing import batch_slices
from sampo.evaluation.context import EvalContext, stage_seed
from sampo.evaluation.protocols import Protocol
from sampo.metrics.frames import HIGHER_IS_BETTER, video_metric
from sampo.metrics.fvd import frechet_distance, gaussian_stats, i3d_features
from sampo.metrics.i3d import MIN_FRAMES
from sampo.metrics.weights import CorruptWeights, MetricWeightsMissing

KEYS = ("psnr", "ssim", "lpips", "fvd")


@dataclass
class PerceptualMetrics:
    psnr: float | None = None  # dB
    ssim: float | None = None
    lpips: float | None = None
    fvd: float | None = None


def perceptual_metrics(ctx: EvalContext, seed: int) -> PerceptualMetrics:
    """PSNR, SSIM, LPIPS and FVD of decoded rollouts against the real frames.

    Streams over the ``samples``: each sample's frames are scored (per clip, averaged over the
    predicted frames) and, for the first ``fvd_samples``, passed through I3D, then dropped, so
    memory does not grow with the number of samples (BAIR: 100 x 256 clips). The per-clip values
    are reduced over samples by ``reduce`` exactly as :func:`~sampo.metrics.frames.video_metric`
    does on the stacked samples. Frames, LPIPS and I3D run on the evaluation device; the I3D
    features of the real clips are computed once and reused by every seed."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    out = PerceptualMetrics()
    pick = data.video_windows if p.clips == "first" else data.windows
    points = pick(p.context, p.horizon, p.num_videos)
    if not points:
        for k in KEYS:
            ctx.note(k, f"no window of {p.context}+{p.horizon} frames in split {p.split!r}")
        return out
    if len(points) < p.num_videos:
        ctx.note("num_videos", f"{len(points)} windows available, protocol asks {p.num_videos}")
    ctx.counts["videos"] = len(points)
    dev = ctx.device
    truth = data.frame_clips(points, p.context, p.horizon).to(dev)  # (B, Tc + H, 3, h, w)
    future = truth[:, p.context :]
    real_feats = _fvd_real_features(ctx, truth)
    fvd_k = p.fvd_samples_used if real_feats is not None else 0
    scores: dict[str, list[torch.Tensor]] = {"psnr": [], "ssim": [], "lpips": []}  # [(B,)] x N
    gen_feats: list[torch.Tensor] = []
    lpips_ok = True
    bar = tqdm(
        total=p.samples * len(points),
        desc=f"rollouts (seed {seed})",
        disable=not o.progress,
        leave=False,
    )
    cond = model.cfg.action_conditioned
    for i in range(p.samples):
        parts = []
        for j, sl in enumerate(batch_slices(len(points), o.batch_size)):
            a = data.anchors(points[sl], p.context, p.horizon)
            r = model.rollout(
                a.context,
                a.actions if cond else None,
                horizon=None if cond else p.horizon,
                context_actions=a.context_actions if cond and p.context > 1 else None,
                tokenizer=ctx.tokenizer,
                seed=stage_seed(seed, 1, i, j),
                decode=True,
                dtype=o.dtype,
            )
            parts.append(r.frames.float().to(dev).clamp(0, 1))
            bar.update(len(a))
        pred = torch.cat(parts)  # (B, H, 3, h, w): sample i of every clip
        scores["psnr"].append(video_metric(pred, future, "psnr").cpu())
        scores["ssim"].append(video_metric(pred, future, "ssim").cpu())
        if lpips_ok:
            v = _lpips(ctx, pred, future)
            lpips_ok = v is not None  # a failure is noted once, not retried per sample
            scores["lpips"] = scores["lpips"] + [v] if lpips_ok else []
        if i < fvd_k:
            f = _i3d(ctx, _fvd_clip(p, torch.cat([truth[:, : p.context], pred], dim=1)))
            if f is None:
                fvd_k, gen_feats = 0, []
            else:
                gen_feats.append(f)
        if ctx.artifacts.grid is None:
            k = min(4, len(points))
            full = torch.cat([truth[:k, : p.context], pred[:k]], dim=1)
            ctx.artifacts.grid = (truth[:k].cpu().numpy(), full.cpu().numpy())
    bar.close()
    for key, vals in scores.items():
        if vals:
            setattr(out, key, float(_reduce_samples(vals, key, p.reduce).mean()))
    if gen_feats:
        gen = torch.cat(gen_feats)
        ctx.counts["fvd_real_videos"], ctx.counts["fvd_generated_videos"] = (
            len(real_feats),
            len(gen),
        )
        out.fvd = frechet_distance(*gaussian_stats(real_feats), *gaussian_stats(gen))
    return out


def _reduce_samples(values: list[torch.Tensor], metric: str, reduce: str) -> torch.Tensor:
    """Per-clip values of N samples ``[(B,)] x N`` -> ``(B,)``: their mean, or the best one
    (highest PSNR / SSIM, lowest LPIPS), as in :func:`~sampo.metrics.frames.video_metric`."""
    x = torch.stack(values)  # (N, B)
    if reduce == "mean":
        return x.mean(0)
    return x.max(0).values if HIGHER_IS_BETTER[metric] else x.min(0).values


def _lpips(ctx: EvalContext, pred: torch.Tensor, future: torch.Tensor) -> torch.Tensor | None:
    """Per-clip LPIPS ``(B,)`` of one sample, or None with the reason noted."""
    o = ctx.options
    try:
        v = video_metric(
            pred,
            future,
            "lpips",
            net=o.lpips_net or ctx.protocol.lpips_net,
            cache_dir=o.metrics_cache_dir,
        )
    except (MetricWeightsMissing, CorruptWeights) as exc:
        ctx.note("lpips", str(exc))
        return None
    except ValueError as exc:  # e.g. frames smaller than the network's receptive field
        ctx.note("lpips", f"not computed: {exc}")
        return None
    return v.cpu()


def _fvd_clip(p: Protocol, clips: torch.Tensor) -> torch.Tensor:
    """The frames of a clip ``(B, Tc + H, ...)`` that FVD sees (context per protocol)."""
    return clips if p.fvd_include_context else clips[:, p.context :]


def _fvd_real_features(ctx: EvalContext, truth: torch.Tensor) -> torch.Tensor | None:
    """I3D features of the real clips (once per evaluation), or None with the reason noted."""
    art = ctx.artifacts
    if art.fvd_real_done:
        return art.fvd_real
    real = _fvd_clip(ctx.protocol, truth)
    feats = None
    if real.shape[1] < MIN_FRAMES:
        ctx.note("fvd", f"clips of {real.shape[1]} frames; the I3D of FVD needs >= {MIN_FRAMES}")
    elif len(real) < 2:
        ctx.note("fvd", "FVD needs at least 2 real videos")
    else:
        feats = _i3d(ctx, real, progress=ctx.options.progress)
    art.fvd_real, art.fvd_real_done = feats, True
    return feats


def _i3d(ctx: EvalContext, videos: torch.Tensor, progress: bool = False) -> torch.Tensor | None:
    """I3D features ``(N, 400)`` on the evaluation device, or None with the reason noted."""
    o = ctx.options
    try:
        return i3d_features(
            videos,
            precision=o.fvd_precision,
            device=ctx.device,
            progress=progress,
            cache_dir=o.metrics_cache_dir,
        )
    except (MetricWeightsMissing, CorruptWeights) as exc:
        ctx.note("fvd", str(exc))
        return None
