"""``sampo play [CHECKPOINT] [--port P] [--host 127.0.0.1]``: steer the agent inside the world
model from a local web page (:mod:`sampo.apps.play`)."""

from __future__ import annotations

import argparse

from sampo.cli.common import add_checkpoint, add_inference, add_ode_steps, inference_overrides


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "play",
        help="steer the agent inside the world model from a local web page",
        description="Serve a local page on which a person steers the agent inside the world "
        "model: on PushT the pointer gives the agent's target point (the action is target - "
        "agent, in the dataset's units), other action spaces get sliders and keys. Each frame "
        "is one incremental step of the model, beside the real simulator driven by the same "
        "actions (PushT). The page shows frames/s and step latency, and has reset and record "
        "(download the session as mp4). CHECKPOINT is a saved world model or a `sampo train` "
        "run directory (then --data gives its episode store); without it, the shipped model.",
    )
    add_checkpoint(p)
    p.add_argument("--data", metavar="DIR", help="episode store of the model (contexts, bounds)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default: 127.0.0.1)")
    p.add_argument("--port", type=int, default=8765, help="port (default: 8765; 0: a free one)")
    add_ode_steps(p)
    p.add_argument(
        "--dtype",
        choices=("auto", "float32", "bfloat16"),
        default="float32",
        help="inference precision (default: float32, the faster one at batch 1 on CPU)",
    )
    p.add_argument("--threads", type=int, default=1, help="torch threads (default: 1)")
    p.add_argument(
        "--max-fps",
        type=float,
        default=0.0,
        help="cap on frames per second (default: 0, as fast as the model runs)",
    )
    p.add_argument(
        "--agent",
        choices=("detector", "head"),
        default="detector",
        help="PushT: read the agent's position from the imagined frame with the "
        "detector (default) or the proprioception head",
    )
    p.add_argument("--no-real", action="store_true", help="no real simulator beside the model")
    p.add_argument(
        "--idle",
        type=float,
        default=120.0,
        metavar="S",
        help="pause a session after S seconds without input (default: 120)",
    )
    add_inference(p)
    p.set_defaults(func=cmd_play)  # fmt: skip


def cmd_play(args: argparse.Namespace) -> int:
    import torch

    from sampo.apps.play import load_play_world, serve

    if not 0 <= args.port <= 65535:
        raise ValueError(f"--port: must be in 0 .. 65535, got {args.port}")
    if args.threads < 1 or args.max_fps < 0 or args.idle <= 0:
        raise ValueError("--threads must be >= 1, --max-fps >= 0 and --idle > 0")
    torch.set_num_threads(args.threads)
    inference = inference_overrides(args)
    world = load_play_world(args.checkpoint, args.data, args.ode_steps, args.dtype, args.agent,
                            inference)  # fmt: skip
    serve(world, args.host, args.port, real=not args.no_real, max_fps=args.max_fps,
          idle_s=args.idle)  # fmt: skip
    return 0
