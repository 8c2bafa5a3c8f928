"""``sampo rollout [CHECKPOINT] --data DIR --episode N --out OUT.mp4``: an imagined episode beside
the real one (:mod:`sampo.apps.rollout_video`)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from sampo.cli.common import add_checkpoint, add_inference, add_ode_steps, inference_overrides


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "rollout",
        help="video of an imagined episode beside the real one, with per-frame PSNR",
        description="Imagine episode N of --data with the world model from its first --context "
        "real frames (from --start), under the episode's true actions or those of --actions "
        "(.npy (K, A) or .json, raw units), and write OUT.mp4 (real | imagined, frame index and "
        "per-frame PSNR drawn on) and OUT.png (a strip of frames, real above imagined). "
        "CHECKPOINT is a saved world model or a `sampo train` run directory; without it, the "
        "shipped model (sampo.pretrained('pusht')).",
    )
    add_checkpoint(p)
    p.add_argument("--data", metavar="DIR", required=True, help="episode store")
    p.add_argument("--episode", type=int, default=0, metavar="N", help="episode index (0)")
    p.add_argument("--out", metavar="OUT.mp4", required=True, help="video to write")
    p.add_argument("--actions", metavar="FILE", help="actions to imagine under (.npy / .json)")
    p.add_argument("--start", type=int, default=0, metavar="T", help="first context frame (0)")
    p.add_argument("--steps", type=int, metavar="K", help="imagined frames (default: all)")
    p.add_argument("--context", type=int, default=2, metavar="TC", help="real context frames (2)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed (0)")
    add_ode_steps(p)
    p.add_argument(
        "--dtype",
        choices=("auto", "float32", "bfloat16"),
        help="inference precision (default: the model's)",
    )
    add_inference(p)
    p.set_defaults(func=cmd_rollout)  # fmt: skip


def cmd_rollout(args: argparse.Namespace) -> int:
    from sampo.apps.rollout_video import RolloutVideoConfig, rollout_video
    from sampo.control.pretrained import resolve_checkpoint

    inference = inference_overrides(args)
    out = Path(args.out)
    if out.suffix.lower() not in ("", ".mp4", ".gif") or out.is_dir():
        raise ValueError(
            f"--out {args.out}: writes OUT.mp4 (OUT.gif without an H.264 encoder) and OUT.png; "
            "give a file name ending in .mp4"
        )
    ckpt = resolve_checkpoint(args.checkpoint)
    cfg = RolloutVideoConfig(inference=inference,
        episode=args.episode, start=args.start, steps=args.steps, context=args.context,
        seed=args.seed, ode_steps=list(args.ode_steps or []), dtype=args.dtype,
    )  # fmt: skip
    res = rollout_video(ckpt, args.data, args.out, cfg, actions_file=args.actions)
    mean = res["mean_psnr"]
    print(json.dumps({k: v for k, v in res.items() if k != "psnr"}, indent=2))
    shown = "n/a" if mean is None else f"{mean:.2f} dB"
    n = len(res["psnr"])
    print(f"rollout  {res['video']}  {res['strip']}  mean PSNR {shown} over {n} frames")
    return 0
