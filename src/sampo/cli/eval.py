"""``sampo eval CHECKPOINT --data DIR --protocol NAME --out OUT``: the evaluation report.

Thin layer over :func:`sampo.evaluation.evaluate.evaluate`; ``key=value`` arguments override
fields of the protocol (``num_videos=16 cf_chunk=4``).
"""

from __future__ import annotations

import argparse
import re
from pathlib import Path

from sampo.evaluation.protocols import PROTOCOLS


def register(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "eval",
        help="evaluate a world model: perceptual and world-model-native metrics, report",
        description=(
            "Evaluate a saved world model (WorldModel.save_pretrained, or a `sampo train` run "
            "directory) on the held-out split of --data under a protocol. Writes OUT/metrics.json "
            "(psnr, ssim, lpips, fvd, aa_cos, action_gain, cf_acc, noop_res, drift_100, the "
            "PushT gains; null with the reason "
            "under notes when a metric cannot be computed), OUT/report.md, drift and action-energy "
            "plots, a ground truth vs prediction video and strip, and the counterfactual figure. "
            f"Protocols: {', '.join(sorted(PROTOCOLS))}, or a YAML file of protocol fields."
        ),
    )
    p.add_argument(
        "checkpoint",
        nargs="?",  # required, checked in cmd_eval: argparse's message would list key=value too
        metavar="CHECKPOINT",
        help="saved world model, run directory or pretrained:NAME (a shipped model)",
    )
    p.add_argument("--data", metavar="DIR", required=True, help="episode store to evaluate on")
    p.add_argument("--out", metavar="DIR", required=True, help="report directory to write")
    p.add_argument(
        "--protocol",
        default=None,
        metavar="NAME",
        help="evaluation protocol (default: pusht for PushT data, else generic)",
    )
    p.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="N",
        help="sampling seeds (default: the protocol's, else 0); several give mean ± std",
    )
    p.add_argument("--tokenizer", metavar="DIR", help="tokenizer to use instead of the saved one")
    p.add_argument(
        "--latents",
        metavar="DIR",
        help="latent cache of the tokenizer and data (default: DATA/latents if it "
        "matches, else encode with the tokenizer)",
    )
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N | auto (default: cpu)")
    p.add_argument(
        "--dtype",
        choices=("auto", "float32", "bfloat16"),
        help="inference precision (default: the model's inference_dtype)",
    )
    p.add_argument("--batch-size", type=int, default=32, help="clips per rollout batch (32)")
    p.add_argument(
        "--metrics-cache",
        metavar="DIR",
        help="LPIPS / I3D weights folder (default: $SAMPO_CACHE_DIR)",
    )
    p.add_argument(
        "--no-perceptual",
        action="store_true",
        help="latent metrics only: no decoding, PSNR / SSIM / LPIPS / FVD are null",
    )
    p.add_argument("--no-figures", action="store_true", help="no plots, videos or figures")
    p.add_argument("--quiet", action="store_true", help="no progress bars")
    p.add_argument(
        "overrides",
        nargs="*",
        metavar="key=value",
        help="protocol field overrides; model.KEY=VALUE sets an inference option of the model "
        "(model.rectification=true, model.rectification_strength=0.5, model.sample_temperature, "
        "model.ode_steps=[2,2,2,2], model.action_guidance=2)",
    )
    p.set_defaults(func=cmd_eval)


def default_protocol(data) -> str:
    """``pusht`` for a PushT store, else ``generic`` (the same numbers, no PushT label)."""
    from sampo.data.store import read_meta
    from sampo.evaluation.gains import is_pusht

    try:
        meta = read_meta(data)
    except (OSError, ValueError):  # the evaluation itself names what is wrong with the inputs
        return "pusht"
    return "pusht" if is_pusht(meta) else "generic"


def cmd_eval(args: argparse.Namespace) -> int:
    from sampo.control.pretrained import PREFIX as PRETRAINED_PREFIX
    from sampo.control.pretrained import resolve_checkpoint
    from sampo.evaluation.evaluate import EvalOptions, evaluate
    from sampo.evaluation.report import DESCRIPTIONS, METRIC_KEYS

    looks_like_override = args.checkpoint is not None and re.match(
        r"[A-Za-z_][\w.]*=", args.checkpoint
    )
    if args.checkpoint is None or (looks_like_override and not Path(args.checkpoint).exists()):
        raise ValueError(
            "CHECKPOINT: give the world model to evaluate (a saved model, a run directory or "
            "pretrained:pusht) before any key=value"
        )
    if args.batch_size < 1:
        raise ValueError("--batch-size must be >= 1")
    seeds = args.seeds or []
    if len(set(seeds)) != len(seeds) or any(x < 0 for x in seeds):
        raise ValueError(f"--seeds: need distinct seeds >= 0 (the ± is over seeds), got {seeds}")
    options = EvalOptions(
        device=args.device,
        dtype=args.dtype,
        batch_size=args.batch_size,
        metrics_cache_dir=args.metrics_cache,
        perceptual=not args.no_perceptual,
        figures=not args.no_figures,
        progress=not args.quiet,
    )
    if str(args.checkpoint).startswith(PRETRAINED_PREFIX):  # a shipped model, as elsewhere
        args.checkpoint = str(resolve_checkpoint(args.checkpoint))
    protocol = args.protocol or default_protocol(args.data)
    m = evaluate(
        args.checkpoint,
        args.data,
        protocol,
        args.out,
        seeds=args.seeds,
        overrides=args.overrides,
        tokenizer=args.tokenizer,
        latents=args.latents,
        options=options,
    )
    for key in METRIC_KEYS:
        name, unit = DESCRIPTIONS[key][:2]
        v, sd = m[key], (m.get("std") or {}).get(key)
        text = "null" if v is None else f"{v:.4g}" + (f" ± {sd:.2g}" if sd is not None else "")
        why = f"  ({m['notes'][key]})" if key in m["notes"] else ""  # why null, or a caveat
        print(f"{name:<11} {text} {unit if v is not None else ''}{why}")
    print(f"report     {args.out}/report.md  ({m['timing']['total']:.1f} s)")
    return 0
