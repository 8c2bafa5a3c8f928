"""Benchmark: rollout speed of the world model (Algorithm 2) of a preset, with random weights.

Two settings, in float32 and, where the device has fast bfloat16 matmul, in bf16 autocast:

- video: batch 1, ``--context`` frames encoded by the tokenizer, a ``--horizon`` step rollout,
  decoded to frames (generated frames/s);
- mpc: ``--candidates`` action sequences sharing one context (encoded and planned once), a
  ``--mpc-horizon`` step rollout in latent space (imagined frames/s; ``--decode-candidates`` adds
  decoding).

Speed does not depend on the weights, so the model is untrained; the tokenizer is the real
``sampo.tokenizer.autoencoder.Tokenizer`` with its default config (random weights too).

    .venv/bin/python benchmarks/rollout_speed.py                 # full run
    .venv/bin/python benchmarks/rollout_speed.py --quick         # a few seconds: does it run?

Writes benchmarks/results/rollout_speed.json (``--out``) atomically: the command line, torch
version, thread count, device, settings and the numbers.
"""

from __future__ import annotations

import argparse
import platform
import shlex
import statistics
import sys
import time
from pathlib import Path

import torch

from sampo.core.config import load_config
from sampo.core.io import atomic_write_json
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerConfig
from sampo.world import WorldModel, WorldModelConfig, fast_bf16_available

RESULTS = Path(__file__).parent / "results"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _time_rollout(
    model, tokenizer, device, *, batch, context, horizon, dtype, decode, repeats, warmup, seed
) -> list[float]:
    """Seconds of ``repeats`` rollouts of ``batch`` candidates sharing one context."""
    g = torch.Generator().manual_seed(seed)
    size = tokenizer.cfg.image_size
    frames = torch.randint(0, 256, (1, context, size, size, 3), dtype=torch.uint8, generator=g)
    a_dim = model.cfg.action_dim
    plan = (torch.rand(batch, horizon, a_dim, generator=g) * 2 - 1).to(device)
    ctx_act = (torch.rand(1, context - 1, a_dim, generator=g) * 2 - 1).to(device)
    kw = dict(context_actions=ctx_act, tokenizer=tokenizer, dtype=dtype, decode=decode)
    for i in range(warmup):  # first calls pay for allocation / kernel selection
        model.rollout(frames, plan[:, : min(2, horizon)], seed=seed + i, **kw)
    times = []
    for i in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        out = model.rollout(frames, plan, seed=seed + 100 + i, **kw)
        _sync(device)
        times.append(time.perf_counter() - t0)
        if not all(torch.isfinite(z).all() for z in out.latents):
            raise RuntimeError(f"rollout ({batch} x {horizon}, {dtype}) gave NaN or inf")
    return times


def preset_line(args, device: torch.device) -> str:
    return (
        f"preset {args.preset} on {device} ({torch.get_num_threads()} threads, torch "
        f"{torch.__version__}); median of {args.repeats} run(s)"
    )


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="pusht-quick", help="preset with a 'model' section")
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda[:i]")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument(
        "--dtypes", default="auto", help="auto (float32, plus bfloat16 where fast) or a comma list"
    )
    ap.add_argument("--context", type=int, default=2, help="context frames")
    ap.add_argument("--horizon", type=int, default=16, help="steps of the batch-1 rollout")
    ap.add_argument("--candidates", type=int, default=200, help="MPC candidates per context")
    ap.add_argument("--mpc-horizon", type=int, default=8, help="steps of the MPC rollout")
    ap.add_argument("--decode-candidates", action="store_true", help="decode the MPC rollouts")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs (the median is reported)")
    ap.add_argument("--warmup", type=int, default=1, help="untimed short runs first")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--quick",
        action="store_true",
        help="tiny sizes (2 steps, 8 candidates, 1 repeat): checks that it runs",
    )
    ap.add_argument(
        "--out",
        default=None,
        help="JSON path (default: results/rollout_speed.json; "
        "results/rollout_speed_quick.json with --quick)",
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.horizon, args.candidates, args.mpc_horizon, args.repeats = 2, 8, 2, 1
    if args.context < 1 or args.horizon < 1 or args.mpc_horizon < 1 or args.candidates < 1:
        ap.error("--context, --horizon, --mpc-horizon and --candidates must be >= 1")
    out_path = Path(args.out or RESULTS / f"rollout_speed{'_quick' if args.quick else ''}.json")

    torch.set_num_threads(args.threads)
    if args.device == "auto":
        device = torch.device("cuda" if torch.cuda.is_available() else "cpu")
    else:
        device = torch.device(args.device)
    fast_bf16 = fast_bf16_available(device)
    if args.dtypes == "auto":
        dtypes = ["float32"] + (["bfloat16"] if fast_bf16 else [])
    else:
        dtypes = [d.strip() for d in args.dtypes.split(",") if d.strip()]
        bad = [d for d in dtypes if d not in ("float32", "bfloat16")]
        if bad:
            ap.error(f"--dtypes: unknown {bad} (float32 | bfloat16)")

    cfg = load_config(WorldModelConfig, preset=args.preset, section="model")
    torch.manual_seed(args.seed)
    model = WorldModel(cfg).to(device).eval()
    tokenizer = Tokenizer(TokenizerConfig(latent_channels=cfg.latent_channels)).to(device).eval()
    if tuple(tokenizer.scales) != tuple(cfg.scales):
        raise SystemExit(f"tokenizer scales {tokenizer.scales} != model scales {cfg.scales}")

    settings = [
        ("video", 1, args.horizon, True),
        ("mpc", args.candidates, args.mpc_horizon, args.decode_candidates),
    ]
    rows = []
    print(f"{preset_line(args, device)}")
    for dtype in dtypes:
        for name, batch, horizon, decode in settings:
            times = _time_rollout(
                model,
                tokenizer,
                device,
                batch=batch,
                context=args.context,
                horizon=horizon,
                dtype=dtype,
                decode=decode,
                repeats=args.repeats,
                warmup=args.warmup,
                seed=args.seed,
            )
            sec = statistics.median(times)
            rows.append(
                {
                    "setting": name,
                    "dtype": dtype,
                    "batch": batch,
                    "context": args.context,
                    "horizon": horizon,
                    "decode": decode,
                    "seconds": [round(t, 4) for t in times],
                    "median_s": round(sec, 4),
                    "frames_per_s": round(batch * horizon / sec, 2),
                    "ms_per_step": round(1000 * sec / horizon, 2),
                }
            )
            r = rows[-1]
            print(
                f"{name:6s} {dtype:9s} batch {batch:4d} ctx {args.context} H {horizon:3d} "
                f"decode {str(decode):5s} {r['median_s']:9.3f} s  {r['frames_per_s']:10.2f} "
                f"frames/s  {r['ms_per_step']:9.2f} ms/step",
                flush=True,
            )

    result = {
        "benchmark": "rollout_speed",
        "command": shlex.join(["python", "benchmarks/rollout_speed.py", *(argv or sys.argv[1:])]),
        "quick": args.quick,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "processor": platform.processor() or platform.machine(),
        "fast_bf16": fast_bf16,
        "preset": args.preset,
        "model_parameters": sum(p.numel() for p in model.parameters()),
        "ode_steps": list(cfg.ode_steps),
        "ode_solver": cfg.ode_solver,
        "repeats": args.repeats,
        "results": rows,
    }
    atomic_write_json(out_path, result)
    print(f"wrote {out_path}")
    return result


if __name__ == "__main__":
    main()
