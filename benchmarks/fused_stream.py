"""Benchmark: the fused bf16 path (``fused=True``, the renderer's residual stream in float32 as
the reference) against the same path with the residual stream, its norms and the adaLN modulation
held in bf16 (``VelocityNet.stream``, not used by the library), in one process, interleaved, on
the configuration of issue 13 (random weights perturbed off their zero gates, latents only).

``--compile`` adds both through ``torch.compile`` (``compile=True``; the first call of each
compiles, and switching the stream recompiles, so each variant keeps its own graphs).

Also the gap of each against the reference path (``fast=False``) in the max-abs of the latents,
as a share of their scale (the bound of ``tests/world/test_sampler.py`` is 5 %), on a perturbed
issue-13 model and, with ``--model DIR``, on a trained model.

    python benchmarks/fused_stream.py --threads 1 [--model DIR] [--compile]

Writes benchmarks/results/fused_stream.json (``--out``) atomically.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import issue_config, load_average, machine, median, timed, tune_malloc  # noqa: E402

from sampo.core.io import atomic_write_json  # noqa: E402
from sampo.world import WorldModel  # noqa: E402
from sampo.world.sampler import sampler_for  # noqa: E402

RESULTS = Path(__file__).parent / "results"
VARIANTS = {  # name: (fused, residual stream dtype, compiled)
    "fast": (False, torch.float32, False),
    "fused": (True, torch.float32, False),
    "fused_bf16_stream": (True, torch.bfloat16, False),
}
COMPILED = {
    "compiled": (True, torch.float32, True),
    "compiled_bf16_stream": (True, torch.bfloat16, True),
}


def _inputs(cfg, batch: int, horizon: int, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    z = [torch.randn(1, 2, cfg.latent_channels, s, s, generator=g) for s in cfg.scales]
    ctx_act = torch.rand(1, 1, cfg.action_dim, generator=g) * 2 - 1
    plan = torch.rand(batch, horizon, cfg.action_dim, generator=g) * 2 - 1
    return z, plan, dict(context_actions=ctx_act, dtype="bfloat16", decode=False, seed=seed)


def _run(model, variant: str, z, plan, kw):
    fused, stream, compiled = {**VARIANTS, **COMPILED}[variant]
    sampler = sampler_for(model, torch.bfloat16, fused=fused, compile=compiled)
    sampler.net.stream = stream
    try:
        return model.rollout(z, plan, fused=fused, compile=compiled, **kw)
    finally:  # leave the cached sampler as the library builds it
        sampler.net.stream = torch.float32


def gaps(model, variants, batch: int = 4, horizon: int = 3) -> dict:
    z, plan, kw = _inputs(model.cfg, batch, horizon)
    ref = model.rollout(z, plan, fast=False, **kw).latents
    scale = max(float(x.abs().max()) for x in ref)
    out = {"scale": round(scale, 4)}
    for v in variants:
        got = _run(model, v, z, plan, kw).latents
        gap = max(float((a - b).abs().max()) for a, b in zip(ref, got))
        out[v] = {"max_abs": round(gap, 5), "share_of_scale": round(gap / scale, 5)}
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--model", metavar="DIR", help="a trained model for the gap check")
    ap.add_argument("--settings", default="32x2,1x4", help="comma list of BATCHxHORIZON")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--compile", action="store_true", help="also both streams compiled")
    ap.add_argument("--out", default=str(RESULTS / "fused_stream.json"))
    args = ap.parse_args(argv)
    given = argv if argv is not None else sys.argv[1:]
    torch.set_num_threads(args.threads)
    malloc = tune_malloc()
    variants = {**VARIANTS, **(COMPILED if args.compile else {})}
    torch.manual_seed(0)
    model = WorldModel(issue_config()).eval()
    with torch.no_grad():  # off the zero-initialised gates, so that the blocks act
        g = torch.Generator().manual_seed(1)
        for p in model.parameters():
            p.add_(torch.randn(p.shape, generator=g) * 0.02)
    result = {
        "benchmark": "fused_stream",
        "command": shlex.join(["python", "benchmarks/fused_stream.py", *given]),
        "machine": machine(),
        "malloc_tuned": malloc,
        "gaps": {"issue13_perturbed": gaps(model, variants, 2, 2)},
        "results": [],
    }
    if args.model:
        trained = WorldModel.from_pretrained(args.model).eval()
        result["gaps"][args.model] = gaps(trained, variants)
    print("gaps", result["gaps"], flush=True)
    for item in args.settings.split(","):
        batch, horizon = (int(x) for x in item.split("x"))
        z, plan, kw = _inputs(model.cfg, batch, horizon)
        for v in variants:
            _run(model, v, z, plan[:, :1], kw)  # warm-up
        cpu, wall = {v: [] for v in variants}, {v: [] for v in variants}
        for r in range(args.repeats):
            k = r % len(variants)
            order = list(variants)[k:] + list(variants)[:k]
            if r % 2:  # every pair of variants in both orders
                order.reverse()
            for v in order:
                w, c = timed(lambda v=v, z=z, p=plan, kw=kw: _run(model, v, z, p, kw))
                wall[v].append(round(w, 3))
                cpu[v].append(round(c, 3))
        n = batch * horizon
        row = {"batch": batch, "horizon": horizon, "load_average": load_average()}
        for v in variants:
            row[v] = {
                "cpu_s": cpu[v],
                "wall_s": wall[v],
                "frames_per_s_cpu": round(n / median(cpu[v]), 2),
                "frames_per_s_wall": round(n / median(wall[v]), 2),
            }
        if args.compile:  # a failed compile falls back to eager (with a warning): say so
            compiled = sampler_for(model, torch.bfloat16, fused=True, compile=True)
            row["compiled_ran"] = compiled.compile
        row["bf16_stream_over_fused_cpu"] = round(
            row["fused_bf16_stream"]["frames_per_s_cpu"] / row["fused"]["frames_per_s_cpu"], 3
        )
        if args.compile:
            row["bf16_stream_over_compiled_wall"] = round(
                row["compiled_bf16_stream"]["frames_per_s_wall"]
                / row["compiled"]["frames_per_s_wall"],
                3,
            )
        result["results"].append(row)
        print(
            f"batch {batch} H {horizon}: "
            + ", ".join(f"{v} {row[v]['frames_per_s_cpu']}" for v in variants)
            + f" frames/s cpu; bf16 stream {row['bf16_stream_over_fused_cpu']}x "
            f"(load {row['load_average']})",
            flush=True,
        )
        atomic_write_json(Path(args.out), result)
    print(f"wrote {args.out}")
    return result


if __name__ == "__main__":
    main()
