"""The evaluation pipeline behind ``sampo eval``: a saved world model on the held-out split of an
episode store, under one protocol, for one or several seeds.

Per seed:

1. perceptual metrics (paper Tables I-III): ``num_videos`` windows of ``context + horizon``
   frames, ``samples`` rollouts each (Algorithm 2 from the real context, true actions), decoded
   and scored against the real frames: PSNR / SSIM / LPIPS on the predicted frames, reduced over
   samples by ``reduce`` (mean or best of N), FVD on ``fvd_samples`` samples per clip (with the
   real context frames when ``fvd_include_context``);
2. world-model-native metrics (section IV-D, in latent space): at ``cf_clips`` points, CF Acc
   (eq. 30-31) from the factual and a mismatched chunk of length ``cf_chunk`` under the same
   history, planner state and noise, AA_cos (eq. 29) from the first factual step, E_s(a) along
   the sampled ODE path; No-op Res. (eq. 32) at as many near-null steps; Drift_100 (eq. 33) over a
   ``drift_horizon``-step self-conditioned rollout of ``drift_videos`` episodes.

A metric that cannot be computed is ``None`` with the reason in ``notes`` (passive baselines
have no control residual, a dataset without a_∅ has no no-op steps, missing LPIPS / I3D weights,
clips too short for I3D, ...). The first seed also gives the figures. The report itself is
written by :mod:`sampo.evaluation.report`.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from sampo.core.indexing import batch_slices
from sampo.data.store import EpisodeStore
from sampo.evaluation import figures
from sampo.evaluation.eval_data import EvalData, resolve_latent_cache
from sampo.evaluation.probes import Anchors, counterfactual_probe, flow_probe, predict_chunk
from sampo.evaluation.protocols import Protocol, get_protocol
from sampo.metrics.frames import video_metric
from sampo.metrics.world import action_alignment, counterfactual_accuracy, drift_curve

CONFIG_FILE = "world_model.json"


@dataclass
class EvalOptions:
    device: str = "cpu"  # cpu | cuda | cuda:N | auto
    dtype: str | None = None  # inference dtype (auto | float32 | bfloat16); None: the model's
    batch_size: int = 32  # clips per rollout batch
    lpips_net: str | None = None  # alex | vgg; None: the protocol's
    fvd_precision: str = "auto"  # I3D: fp32 | bf16 | auto
    metrics_cache_dir: str | None = None  # LPIPS / I3D weights (default: $SAMPO_CACHE_DIR)
    perceptual: bool = True  # decode and score frames (PSNR, SSIM, LPIPS, FVD)
    figures: bool = True
    progress: bool = True


@dataclass
class EvalContext:
    model: Any
    tokenizer: Any
    data: EvalData
    protocol: Protocol
    options: EvalOptions
    notes: dict[str, str] = field(default_factory=dict)
    counts: dict[str, int] = field(default_factory=dict)
    artifacts: dict[str, Any] = field(default_factory=dict)  # first seed: what figures show

    def note(self, key: str, why: str) -> None:
        self.notes.setdefault(key, why)


# ---------------------------------------------------------------------------------- loading


def resolve_checkpoint(path: str | Path) -> Path:
    """A saved world model (``world_model.json``) or a ``sampo train`` run directory (its
    ``model/``)."""
    path = Path(path)
    for cand in (path, path / "model"):
        if (cand / CONFIG_FILE).exists():
            return cand
    if not path.exists():
        raise FileNotFoundError(f"{path}: checkpoint not found")
    raise FileNotFoundError(
        f"{path}: no {CONFIG_FILE} here or in {path / 'model'}; pass a directory written by "
        "WorldModel.save_pretrained or a `sampo train` run directory"
    )


def _device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    return torch.device(name)


def _check_compatible(model, tokenizer, store: EpisodeStore, where: Path) -> None:
    cfg, meta = model.cfg, store.meta
    if tuple(tokenizer.scales) != tuple(cfg.scales):
        raise ValueError(
            f"{where}: the model's scales {list(cfg.scales)} differ from the tokenizer's "
            f"{list(tokenizer.scales)}"
        )
    if int(tokenizer.latent_channels) != cfg.latent_channels:
        raise ValueError(
            f"{where}: the model has {cfg.latent_channels} latent channels, the tokenizer "
            f"{tokenizer.latent_channels}"
        )
    size = getattr(getattr(tokenizer, "cfg", None), "image_size", None)
    if size is not None and tuple(meta.image_shape[:2]) != (size, size):
        raise ValueError(
            f"{store.root / 'meta.json'}: frames are {tuple(meta.image_shape)}, the tokenizer "
            f"takes {size}x{size}"
        )
    if cfg.action_conditioned:
        if meta.action_free:
            raise ValueError(
                f"{store.root}: the model is action-conditioned, the data has no actions"
            )
        if meta.action_dim != cfg.action_dim:
            raise ValueError(
                f"{store.root / 'meta.json'}: field 'action_dim' is {meta.action_dim}, the model "
                f"takes {cfg.action_dim}"
            )


# ---------------------------------------------------------------------------------- helpers


def _seed(seed: int, *parts: int) -> int:
    s = seed
    for p in parts:
        s = (s * 1_000_003 + p) % (2**62)
    return s


def _subset(a: Anchors, sl: slice | list[int]) -> Anchors:
    def pick(x):
        return None if x is None else x[sl]

    return Anchors(
        [z[sl] for z in a.context],
        pick(a.context_actions),
        [z[sl] for z in a.future],
        pick(a.actions),
    )


def _mean_list(x: torch.Tensor | None) -> list[float] | None:
    return None if x is None else [float(v) for v in x.double().mean(0)]


# ---------------------------------------------------------------------------------- perceptual


def perceptual_metrics(ctx: EvalContext, seed: int) -> dict[str, Any]:
    """PSNR, SSIM, LPIPS and FVD of decoded rollouts against the real frames.

    Streams over the ``samples``: each sample's frames are scored (per clip, averaged over the
    predicted frames) and, for the first ``fvd_samples``, passed through I3D, then dropped, so
    memory does not grow with the number of samples (BAIR: 100 x 256 clips). The per-clip values
    are reduced over samples by ``reduce`` exactly as :func:`~sampo.metrics.frames.video_metric`
    does on the stacked samples. Frames, LPIPS and I3D run on the evaluation device; the I3D
    features of the real clips are computed once and reused by every seed."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    out: dict[str, Any] = dict.fromkeys(("psnr", "ssim", "lpips", "fvd"))
    pick = data.video_windows if p.clips == "first" else data.windows
    points = pick(p.context, p.horizon, p.num_videos)
    if not points:
        for k in out:
            ctx.note(k, f"no window of {p.context}+{p.horizon} frames in split {p.split!r}")
        return out
    if len(points) < p.num_videos:
        ctx.note("num_videos", f"{len(points)} windows available, protocol asks {p.num_videos}")
    ctx.counts["videos"] = len(points)
    dev = _device(o.device)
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
                seed=_seed(seed, 1, i, j),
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
        if "grid" not in ctx.artifacts:
            k = min(4, len(points))
            full = torch.cat([truth[:k, : p.context], pred[:k]], dim=1)
            ctx.artifacts["grid"] = (truth[:k].cpu().numpy(), full.cpu().numpy())
    bar.close()
    for key, vals in scores.items():
        if vals:
            out[key] = float(_reduce_samples(vals, key, p.reduce).mean())
    if gen_feats:
        from sampo.metrics.fvd import frechet_distance, gaussian_stats

        gen = torch.cat(gen_feats)
        ctx.counts["fvd_real_videos"], ctx.counts["fvd_generated_videos"] = (
            len(real_feats),
            len(gen),
        )
        out["fvd"] = frechet_distance(*gaussian_stats(real_feats), *gaussian_stats(gen))
    return out


def _reduce_samples(values: list[torch.Tensor], metric: str, reduce: str) -> torch.Tensor:
    """Per-clip values of N samples ``[(B,)] x N`` -> ``(B,)``: their mean, or the best one
    (highest PSNR / SSIM, lowest LPIPS), as in :func:`~sampo.metrics.frames.video_metric`."""
    from sampo.metrics.frames import HIGHER_IS_BETTER

    x = torch.stack(values)  # (N, B)
    if reduce == "mean":
        return x.mean(0)
    return x.max(0).values if HIGHER_IS_BETTER[metric] else x.min(0).values


def _lpips(ctx: EvalContext, pred: torch.Tensor, future: torch.Tensor) -> torch.Tensor | None:
    """Per-clip LPIPS ``(B,)`` of one sample, or None with the reason noted."""
    from sampo.metrics.weights import CorruptWeights, MetricWeightsMissing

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
    from sampo.metrics.i3d import MIN_FRAMES

    if "fvd_real" in ctx.artifacts:
        return ctx.artifacts["fvd_real"]
    real = _fvd_clip(ctx.protocol, truth)
    feats = None
    if real.shape[1] < MIN_FRAMES:
        ctx.note("fvd", f"clips of {real.shape[1]} frames; the I3D of FVD needs >= {MIN_FRAMES}")
    elif len(real) < 2:
        ctx.note("fvd", "FVD needs at least 2 real videos")
    else:
        feats = _i3d(ctx, real, progress=ctx.options.progress)
    ctx.artifacts["fvd_real"] = feats
    return feats


def _i3d(ctx: EvalContext, videos: torch.Tensor, progress: bool = False) -> torch.Tensor | None:
    """I3D features ``(N, 400)`` on the evaluation device, or None with the reason noted."""
    from sampo.metrics.fvd import i3d_features
    from sampo.metrics.weights import CorruptWeights, MetricWeightsMissing

    o = ctx.options
    try:
        return i3d_features(
            videos,
            precision=o.fvd_precision,
            device=_device(o.device),
            progress=progress,
            cache_dir=o.metrics_cache_dir,
        )
    except (MetricWeightsMissing, CorruptWeights) as exc:
        ctx.note("fvd", str(exc))
        return None


# ---------------------------------------------------------------------------------- latent


def world_metrics(ctx: EvalContext, seed: int) -> dict[str, Any]:
    """AA_cos, CF Acc, E_s(a) and No-op Res. (section IV-D) in latent space."""
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    cfg = model.cfg
    out: dict[str, Any] = dict.fromkeys(
        (
            "aa_cos",
            "cf_acc",
            "noop_res",
            "action_energy",
            "aa_cos_per_scale",
            "action_energy_per_scale",
            "noop_res_per_scale",
        )
    )
    points = data.windows(p.context, p.cf_chunk, p.cf_clips)
    if not points:
        for k in ("aa_cos", "cf_acc"):
            ctx.note(k, f"no point with {p.context} context frames and {p.cf_chunk} after it")
    else:
        anchors = data.anchors(points, p.context, p.cf_chunk)
        out.update(_counterfactual_and_alignment(ctx, anchors, points, seed))
        energy = torch.cat(
            [
                flow_probe(model, _subset(anchors, sl), _seed(seed, 3, j), o.dtype).action_energy
                for j, sl in enumerate(batch_slices(len(anchors), o.batch_size))
            ]
        )
        out["action_energy_per_scale"] = _mean_list(energy)
        out["action_energy"] = float(energy.double().mean())
        if not cfg.action_conditioned:
            ctx.note("action_energy", "the model is action-free: v^s does not take a, E_s = 0")
    out.update(_noop(ctx, seed))
    return out


def _counterfactual_and_alignment(ctx: EvalContext, anchors: Anchors, points, seed: int):
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    res: dict[str, Any] = {}
    ctx.counts["cf_points"] = len(anchors)
    if model.cfg.action_conditioned:
        negs = data.mismatched_chunks(points, p.cf_chunk, p.cf_delta_a)
        valid = torch.tensor([n is not None for n in negs])
        # points without a valid pair keep their factual chunk, so that every batch (and hence
        # its sampling noise) is the same as for the factual rollout; they are dropped below
        neg = torch.stack([anchors.actions[i] if n is None else n[0] for i, n in enumerate(negs)])
        d_pos, d_neg, first = [], [], []
        for j, sl in enumerate(batch_slices(len(anchors), o.batch_size)):
            cf = counterfactual_probe(
                model, _subset(anchors, sl), neg[sl], _seed(seed, 2, j), p.cf_compare, o.dtype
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
        res["cf_acc"] = counterfactual_accuracy(d_pos[valid], d_neg[valid])
        if res["cf_acc"] is None:
            ctx.note("cf_acc", "no counterfactual pair with distinct actions")
        pred = [torch.cat([f[s] for f in first]) for s in range(model.cfg.num_scales)]
    else:
        ctx.note("cf_acc", "the model is action-free: there is no action to replace")
        first = []
        for j, sl in enumerate(batch_slices(len(anchors), o.batch_size)):
            b = _subset(anchors, sl)
            z = predict_chunk(model, b.context, None, None, _seed(seed, 2, j), 1, o.dtype)
            first.append([x[:, 0] for x in z])
        pred = [torch.cat([f[s] for f in first]) for s in range(model.cfg.num_scales)]
    dev = next(model.parameters()).device
    current = [z[:, -1].to(dev) for z in anchors.context]
    target = [z[:, 0].to(dev) for z in anchors.future]
    al = action_alignment(model.pool, current, [z.to(dev) for z in pred], target, p.aa_min_motion)
    res["aa_cos"], res["aa_cos_per_scale"] = al.mean, al.per_scale
    ctx.counts["aa_pairs"] = al.pairs
    if al.mean is None:
        ctx.note("aa_cos", f"no step with true pooled motion > {p.aa_min_motion}")
    elif 0 in al.per_scale_pairs:
        empty = [s for s, n in enumerate(al.per_scale_pairs) if n == 0]
        ctx.note(
            "aa_cos_per_scale",
            f"no step with true pooled motion > {p.aa_min_motion} at scales {empty} "
            "(0 = coarsest): null there",
        )
    return res


def _noop(ctx: EvalContext, seed: int) -> dict[str, Any]:
    p, o, data, model = ctx.protocol, ctx.options, ctx.data, ctx.model
    none = {"noop_res": None, "noop_res_per_scale": None}
    if not model.cfg.action_conditioned:
        ctx.note("noop_res", "the model is action-free")
        return none
    if not model.cfg.uses_acvf:
        ctx.note(
            "noop_res",
            f"passive action conditioning ({model.cfg.action_mode}): the "
            "velocity has no separate control residual",
        )
        return none
    if not data.has_noop:
        ctx.note("noop_res", "the dataset has no no-op action a_∅ (noop_action is null)")
        return none
    points = data.noop_points(p.context, p.cf_clips)
    ctx.counts["noop_steps"] = len(points)
    if not points:
        ctx.note("noop_res", f"no near-null step in split {p.split!r}")
        return none
    anchors = data.anchors(points, p.context, 1)
    ratio = torch.cat(
        [
            flow_probe(model, _subset(anchors, sl), _seed(seed, 4, j), o.dtype).noop_residual
            for j, sl in enumerate(batch_slices(len(anchors), o.batch_size))
        ]
    )
    return {"noop_res": float(ratio.double().mean()), "noop_res_per_scale": _mean_list(ratio)}


def drift_metric(ctx: EvalContext, seed: int) -> dict[str, Any]:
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
        return {"drift_100": None, "drift_curve": None}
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
        _seed(seed, 5),
        horizon=horizon,
        dtype=o.dtype,
    )
    curve = drift_curve(pred, anchors.future)
    return {"drift_100": float(curve.mean()), "drift_curve": [float(c) for c in curve]}


# ---------------------------------------------------------------------------------- figures


def counterfactual_branches(ctx: EvalContext, seed: int, steps: int = 8) -> None:
    """Fig. 5: one real history, its factual chunk and two mismatched ones, shared noise."""
    p, data, model = ctx.protocol, ctx.data, ctx.model
    if not model.cfg.action_conditioned:
        ctx.note("counterfactual_figure", "the model is action-free")
        return
    steps = min(steps, p.horizon)
    cands = data.windows(p.context, steps, 64)
    if not cands:
        return
    strength = [float(data.actions(e)[t : t + steps].norm()) for e, t in cands]
    pt = cands[int(np.argmax(strength))]
    # visibly different chunks where the data has them (per-step RMS difference > 0.5)
    negs = data.mismatched_chunks([pt], steps, max(p.cf_delta_a, 0.5 * steps**0.5), count=2)[0]
    if negs is None:
        negs = data.mismatched_chunks([pt], steps, p.cf_delta_a, count=2)[0]
    if negs is None:
        ctx.note("counterfactual_figure", "no two mismatched action chunks found")
        return
    a = data.anchors([pt], p.context, steps)
    chunks = torch.stack([a.actions[0], *negs])  # (3, L, A)
    r = model.rollout(
        a.context,
        chunks,
        context_actions=a.context_actions if p.context > 1 else None,
        tokenizer=ctx.tokenizer,
        seed=_seed(seed, 6),
        shared_noise=True,
        decode=True,
        dtype=ctx.options.dtype,
    )
    truth = data.frame_clips([pt], p.context, steps)[0]  # (T, 3, H, W)
    pred = r.frames.float().cpu().clamp(0, 1)
    branches = torch.cat([truth[: p.context].expand(3, -1, -1, -1, -1), pred], dim=1)
    labels = ["factual"] + [f"mismatched {i + 1}" for i in range(2)]
    labels = [
        f"{name}\nmean ā ({', '.join(f'{v:+.2f}' for v in c.mean(0).tolist())})"
        for name, c in zip(labels, chunks)
    ]
    ctx.artifacts["counterfactual"] = (truth.numpy(), branches.numpy(), labels, pt)


def write_figures(ctx: EvalContext, per_seed: list[dict[str, Any]], out: Path) -> list[str]:
    files = []
    curves = [m["drift_curve"] for m in per_seed if m.get("drift_curve")]
    if curves:
        files.append(figures.plot_drift(curves, out / "drift.png"))
    energies = [m["action_energy_per_scale"] for m in per_seed if m.get("action_energy_per_scale")]
    if energies:
        e = np.asarray(energies)
        std = e.std(0, ddof=1).tolist() if len(e) > 1 else None
        files.append(
            figures.plot_action_energy(
                e.mean(0).tolist(), list(ctx.model.cfg.scales), out / "action_energy.png", std
            )
        )
    if "grid" in ctx.artifacts:
        fps = float(ctx.data.store.meta.fps)
        files += figures.rollout_grid(*ctx.artifacts["grid"], out, fps=fps)
    if "counterfactual" in ctx.artifacts:
        truth, branches, labels, _ = ctx.artifacts["counterfactual"]
        files.append(
            figures.counterfactual_figure(
                truth, branches, labels, ctx.protocol.context, out / "counterfactual.png"
            )
        )
    return [Path(f).name for f in files]


# ---------------------------------------------------------------------------------- pipeline


def evaluate(
    checkpoint: str | Path,
    data: str | Path,
    protocol: str | Protocol = "pusht",
    out: str | Path | None = None,
    seeds: list[int] | None = None,
    overrides: list[str] | None = None,
    tokenizer: str | Path | None = None,
    latents: str | Path | None = None,
    options: EvalOptions | None = None,
) -> dict[str, Any]:
    """``sampo eval``: evaluate ``checkpoint`` on ``data`` under ``protocol`` (a name, a YAML
    file or a :class:`Protocol`; ``overrides`` are its ``key=value`` fields), one run per seed
    (``seeds``, else ``protocol.seeds``, else [0]). ``tokenizer``: use this tokenizer instead of
    the one saved with the model; ``latents``: a latent cache of that tokenizer and the data.
    Writes the report into ``out`` when given; returns the content of ``metrics.json``."""
    from sampo.evaluation.report import build_metrics, write_report
    from sampo.tokenizer.autoencoder import Tokenizer
    from sampo.world.persist import load_tokenizer
    from sampo.world.world_model import WorldModel

    start = time.time()
    o = options or EvalOptions()
    if isinstance(protocol, Protocol):
        proto = protocol
        proto.validate()
    else:
        proto = get_protocol(protocol, overrides)
    dev = _device(o.device)
    ckpt = resolve_checkpoint(checkpoint)
    model = WorldModel.from_pretrained(ckpt, device=dev).eval()
    if tokenizer is not None:
        tok = Tokenizer.from_pretrained(tokenizer, device=dev)
    else:
        tok = load_tokenizer(ckpt, device=dev)
    store = EpisodeStore.open(data)
    _check_compatible(model, tok, store, ckpt)
    cands = [latents] if latents is not None else [Path(data) / "latents"]
    cache, cache_notes = resolve_latent_cache(cands, tok, store)
    if latents is not None and cache is None:
        raise ValueError(cache_notes[0] if cache_notes else f"{latents}: not a latent cache")
    ctx = EvalContext(
        model, tok, EvalData(store, proto.split, list(model.cfg.scales), tok, cache), proto, o
    )
    for n in cache_notes:
        ctx.note("latents", n)
    if proto.resolution != store.meta.image_shape[0]:
        ctx.note(
            "resolution",
            f"protocol {proto.name} is defined at {proto.resolution} px, the "
            f"data is {store.meta.image_shape[0]} px (evaluated as stored)",
        )
    seeds = list(seeds if seeds else proto.seeds or [0])
    per_seed = []
    stages = ["world", "drift"] + (["perceptual"] if o.perceptual else [])
    bar = tqdm(total=len(seeds) * len(stages), desc="eval", disable=not o.progress)
    timing: dict[str, float] = {}
    for seed in seeds:
        m: dict[str, Any] = {}
        for stage in stages:
            bar.set_postfix_str(f"seed {seed}: {stage}")
            t0 = time.time()
            fn = {"world": world_metrics, "drift": drift_metric, "perceptual": perceptual_metrics}[
                stage
            ]
            m.update(fn(ctx, seed))
            timing[stage] = timing.get(stage, 0.0) + time.time() - t0
            bar.update(1)
        per_seed.append(m)
    bar.close()
    if not o.perceptual:
        for k in ("psnr", "ssim", "lpips", "fvd"):
            ctx.note(k, "perceptual metrics switched off (--no-perceptual)")
    files: list[str] = []
    if out is not None and o.figures:
        t0 = time.time()
        if o.perceptual:
            counterfactual_branches(ctx, seeds[0])
        files = write_figures(ctx, per_seed, Path(out))
        timing["figures"] = time.time() - t0
    timing["total"] = time.time() - start
    metrics = build_metrics(
        per_seed,
        seeds,
        ctx.notes,
        ctx.counts,
        protocol=asdict(proto),
        checkpoint=str(Path(checkpoint).resolve()),
        data=str(Path(data).resolve()),
        model=_model_summary(model),
        latents=str(cache.root) if cache is not None else "encoded with the tokenizer",
        timing={k: round(v, 2) for k, v in timing.items()},
    )
    if out is not None:
        write_report(Path(out), metrics, files)
    return metrics


def _model_summary(model) -> dict[str, Any]:
    cfg = model.cfg
    return {
        "action_conditioned": cfg.action_conditioned,
        "action_mode": cfg.action_mode if cfg.action_conditioned else None,
        "planner": cfg.planner,
        "rope": cfg.rope,
        "scales": list(cfg.scales),
        "latent_channels": cfg.latent_channels,
        "ode_solver": cfg.ode_solver,
        "ode_steps": list(cfg.ode_steps),
        "parameters": sum(p.numel() for p in model.parameters()),
    }
