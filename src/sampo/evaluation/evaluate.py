"""The evaluation pipeline behind ``sampo eval``: a saved world model on the held-out split of an
episode store, under one protocol, for one or several seeds.

Per seed, the stages (each a function ``(EvalContext, seed) -> typed result``):

1. ``world``: the world-model-native metrics of section IV-D in latent space
   (:mod:`~sampo.evaluation.native`: CF Acc, AA_cos, E_s(a), and the action gain, ours) and
   No-op Res. on near-null non-zero steps (:mod:`~sampo.evaluation.noop`);
2. ``drift``: Drift_100 (:mod:`~sampo.evaluation.drift`);
3. ``perceptual``: PSNR / SSIM / LPIPS / FVD of decoded rollouts
   (:mod:`~sampo.evaluation.perceptual`), and on PushT the agent's and block's displacement
   gains on decoded frames (:mod:`~sampo.evaluation.gains`, ours).

A metric that cannot be computed is ``None`` with the reason in ``notes`` (passive baselines
have no control residual, a dataset without a_∅ has no no-op steps, missing LPIPS / I3D weights,
clips too short for I3D, ...). The first seed also gives the figures
(:mod:`~sampo.evaluation.branches`). The report itself is written by
:mod:`sampo.evaluation.report`.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from sampo.core.lock import locks_dir
from sampo.core.outdir import check_report_dir
from sampo.evaluation.branches import counterfactual_branches, write_figures
from sampo.evaluation.context import EvalContext, EvalOptions, resolve_device
from sampo.evaluation.drift import DriftMetrics, drift_metric
from sampo.evaluation.eval_data import EvalData
from sampo.evaluation.gains import KEYS as GAIN_KEYS
from sampo.evaluation.gains import PushTGains, pusht_gains
from sampo.evaluation.loading import CONFIG_FILE, load, model_summary, resolve_checkpoint
from sampo.evaluation.native import NativeMetrics, world_metrics
from sampo.evaluation.noop import NoopMetrics, exact_zero_share, noop_metrics
from sampo.evaluation.perceptual import KEYS as PERCEPTUAL_KEYS
from sampo.evaluation.perceptual import PerceptualMetrics, perceptual_metrics
from sampo.evaluation.protocols import Protocol, get_protocol
from sampo.evaluation.report import build_metrics, write_report
from sampo.world.persist import apply_inference_overrides

__all__ = ["CONFIG_FILE", "EvalContext", "EvalOptions", "SeedMetrics", "evaluate"]
__all__ += ["resolve_checkpoint", "world_metrics"]


@dataclass
class SeedMetrics:
    """Everything one seed measured (a stage that did not run leaves its part empty: None)."""

    native: NativeMetrics = field(default_factory=NativeMetrics)
    noop: NoopMetrics = field(default_factory=NoopMetrics)
    drift: DriftMetrics = field(default_factory=DriftMetrics)
    perceptual: PerceptualMetrics = field(default_factory=PerceptualMetrics)
    gains: PushTGains = field(default_factory=PushTGains)

    def flat(self) -> dict[str, Any]:
        """The flat ``key: value`` view that ``metrics.json`` holds per seed."""
        out: dict[str, Any] = {}
        for part in (self.native, self.noop, self.drift, self.perceptual, self.gains):
            out.update(asdict(part))
        return out


def _world(ctx: EvalContext, seed: int, m: SeedMetrics) -> None:
    m.native, m.noop = world_metrics(ctx, seed), noop_metrics(ctx, seed)


def _drift(ctx: EvalContext, seed: int, m: SeedMetrics) -> None:
    m.drift = drift_metric(ctx, seed)


def _perceptual(ctx: EvalContext, seed: int, m: SeedMetrics) -> None:
    m.perceptual, m.gains = perceptual_metrics(ctx, seed), pusht_gains(ctx, seed)


Stage = Callable[[EvalContext, int, SeedMetrics], None]


def run_seed(
    ctx: EvalContext, seed: int, stages: list[tuple[str, Stage]], bar: tqdm, timing: dict
) -> SeedMetrics:
    """Run the stages for one seed, adding each one's seconds to ``timing[name]``."""
    m = SeedMetrics()
    for name, fn in stages:
        bar.set_postfix_str(f"seed {seed}: {name}")
        t0 = time.time()
        fn(ctx, seed, m)
        timing[name] = timing.get(name, 0.0) + time.time() - t0
        bar.update(1)
    return m


# the figures and videos an evaluation may write into its --out
FIGURE_FILES = ("drift.png", "action_energy.png", "rollout_strip.png", "counterfactual.png",
                "rollout_grid.mp4", "rollout_grid.gif")  # fmt: skip


@locks_dir("out", "sampo eval", check=check_report_dir)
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
    start = time.time()
    o = options or EvalOptions()
    model_over = [x for x in overrides or [] if x.startswith("model.")]  # inference options
    overrides = [x for x in overrides or [] if not x.startswith("model.")]
    if isinstance(protocol, Protocol):
        proto = protocol
        proto.validate()
    else:
        proto = get_protocol(protocol, overrides)
    got = load(checkpoint, data, resolve_device(o.device), tokenizer, latents)
    model, store = got.model, got.store
    applied = apply_inference_overrides(model, model_over)  # e.g. model.rectification=true
    eval_data = EvalData(store, proto.split, list(model.cfg.scales), got.tokenizer, got.cache,
                         action_meta=got.actions)  # fmt: skip
    ctx = EvalContext(model, got.tokenizer, eval_data, proto, o)
    for n in got.notes:
        ctx.note("latents", n)
    if applied:
        ctx.note("model", "inference options set for this evaluation: " + " ".join(applied))
    if proto.resolution and proto.resolution != store.meta.image_shape[0]:
        ctx.note(
            "resolution",
            f"protocol {proto.name} is defined at {proto.resolution} px, the "
            f"data is {store.meta.image_shape[0]} px (evaluated as stored)",
        )
    seeds = list(seeds if seeds else proto.seeds or [0])
    stages: list[tuple[str, Stage]] = [("world", _world), ("drift", _drift)]
    if o.perceptual:
        stages.append(("perceptual", _perceptual))
    bar = tqdm(total=len(seeds) * len(stages), desc="eval", disable=not o.progress)
    timing: dict[str, float] = {}
    per_seed = [run_seed(ctx, seed, stages, bar, timing).flat() for seed in seeds]
    bar.close()
    if not o.perceptual:
        for k in PERCEPTUAL_KEYS:
            ctx.note(k, "perceptual metrics switched off (--no-perceptual)")
        for k in GAIN_KEYS:
            ctx.note(k, "needs decoded frames: perceptual metrics switched off (--no-perceptual)")
    files: list[str] = []
    if out is not None and o.figures:
        t0 = time.time()
        if o.perceptual:
            counterfactual_branches(ctx, seeds[0])
        files = write_figures(ctx, per_seed, Path(out))
        timing["figures"] = time.time() - t0
    if out is not None:
        stale = [f for f in FIGURE_FILES if f not in files and (Path(out) / f).exists()]
        for f in stale:  # an earlier evaluation's figures would read as this one's
            (Path(out) / f).unlink()
        if stale:
            ctx.note("figures", f"removed an earlier evaluation's {', '.join(stale)} from {out}")
    timing["total"] = time.time() - start
    metrics = build_metrics(
        per_seed,
        seeds,
        ctx.notes,
        ctx.counts,
        noop_exact_zero_share=exact_zero_share(ctx.counts),
        protocol=asdict(proto),
        checkpoint=str(Path(checkpoint).resolve()),
        data=str(Path(data).resolve()),
        model=model_summary(model),
        latents=str(got.cache.root) if got.cache is not None else "encoded with the tokenizer",
        timing={k: round(v, 2) for k, v in timing.items()},
    )
    if out is not None:
        write_report(Path(out), metrics, files)
    return metrics
