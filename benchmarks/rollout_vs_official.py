"""Benchmark: sampo's rollout side by side with the official SAMPO++ code, in one process.

The configuration of issue 13 (64x64 frames, 16-channel 8x8 latent, scales 1-2-4-8, width 256,
planner 4 and renderer 6 layers, 4 heads, MLP ratio 4, 10 Euler steps per scale, 2 context
frames, 8 predicted frames, decoded), at batch 1 and 32, in float32 and bf16. Variants:

- ``official``: ``SampoPlusModel.rollout`` of a checkout of github.com/SanMumumu/SAMPO_plus_plus
  (``--official PATH``, the directory holding ``sampo_pp/``), with its ``debug`` adapter (the only
  codec that needs no external weights: a fixed linear map, nearly free); bf16 = autocast;
- ``reference``: sampo's ``rollout(fast=False)``, the reference path (bf16 = autocast);
- ``fast``: sampo's default ``rollout`` (held, prepacked weights, flow-time tables; the same
  numbers as the reference);
- ``fused`` (bf16): ``fast`` plus the GELU fused into its matmul (bf16 rounding of the reference);
- ``compiled`` (``--compile``): ``fast`` with the velocity network through ``torch.compile``.

sampo decodes with its real tokenizer (random weights, default config, 16 channels). Variants
run interleaved, ``--repeats`` times; medians of the wall clock and of the process CPU time are
reported with the load average. Without ``--official`` only sampo's variants run.

    python benchmarks/rollout_vs_official.py --official ~/src/SAMPO_plus_plus --threads 1
    python benchmarks/rollout_vs_official.py --quick          # seconds: does it run?

Writes benchmarks/results/rollout_vs_official.json (``--out``): command, machine, load, figures.
"""

from __future__ import annotations

import argparse
import contextlib
import shlex
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import (  # noqa: E402
    issue_config,
    load_average,
    machine,
    median,
    resumable_rows,
    timed,
    tune_malloc,
)

from sampo.core.io import atomic_write_json  # noqa: E402
from sampo.tokenizer.autoencoder import Tokenizer  # noqa: E402
from sampo.tokenizer.config import TokenizerConfig  # noqa: E402
from sampo.world import WorldModel  # noqa: E402

RESULTS = Path(__file__).parent / "results"
DTYPES = {"fp32": "float32", "bf16": "bfloat16"}


def load_official(path: str):
    """``(model, adapter)`` of the official code at the issue's configuration."""
    root = Path(path).expanduser()
    if (root / "__init__.py").exists() and root.name == "sampo_pp":
        root = root.parent
    if not (root / "sampo_pp" / "__init__.py").exists():
        raise SystemExit(
            f"--official: {root} holds no sampo_pp/ package (a SAMPO_plus_plus checkout)"
        )
    sys.path.insert(0, str(root))
    from sampo_pp import AdapterConfig, ContinuousLatentAdapter, build_sampo_plus

    adapter = ContinuousLatentAdapter(
        AdapterConfig(backend="debug", latent_channels=16, latent_scales=(1, 2, 4, 8),
                      latent_resolution=8, input_resolution=64)
    ).eval()  # fmt: skip
    torch.manual_seed(0)
    model = build_sampo_plus(
        adapter, context_length=2, latent_scales=(1, 2, 4, 8), action_dim=2, plan_size=256,
        planner_hidden_size=256, planner_num_layers=4, planner_num_heads=4,
        renderer_hidden_size=256, renderer_num_layers=6, renderer_num_heads=4, mlp_ratio=4.0,
    ).eval()  # fmt: skip
    return model, adapter


def runners(batch: int, dtype: str, horizon: int, official, sampo, tokenizer, compile_: bool):
    """name -> fn(h) running an ``h``-frame rollout of the setting."""
    g = torch.Generator().manual_seed(0)
    frames = torch.randint(0, 256, (batch, 2, 64, 64, 3), dtype=torch.uint8, generator=g)
    acts = torch.rand(batch, 2 + horizon, 2, generator=g) * 2 - 1
    out = {}
    if official is not None:
        model, adapter = official
        ctx = frames.permute(0, 1, 4, 2, 3).float() / 255.0

        def run_official(h):
            cast = torch.autocast("cpu", torch.bfloat16) if dtype == "bfloat16" else None
            with cast or contextlib.nullcontext():
                return model.rollout(adapter, ctx, acts[:, : 2 + h], num_future_frames=h,
                                     num_flow_steps=10)  # fmt: skip

        out["official"] = run_official
    variants = {"reference": dict(fast=False), "fast": dict(fast=True)}
    if dtype == "bfloat16":
        variants["fused"] = dict(fast=True, fused=True)
    if compile_:
        variants["compiled"] = dict(fast=True, compile=True, fused=dtype == "bfloat16")
    for name, kw in variants.items():

        def run(h, kw=kw):
            return sampo.rollout(
                frames, acts[:, 2 : 2 + h], context_actions=acts[:, 1:2], tokenizer=tokenizer,
                dtype=dtype, decode=True, seed=1, **kw,
            )  # fmt: skip

        out[name] = run
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--official", default=None, help="checkout of SAMPO_plus_plus (holds sampo_pp/)"
    )
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (OMP)")
    ap.add_argument("--settings", default="fp32:1,fp32:32,bf16:1,bf16:32", help="dtype:batch list")
    ap.add_argument("--horizon", type=int, default=8, help="predicted frames")
    ap.add_argument("--repeats", type=int, default=3, help="interleaved timed runs per variant")
    ap.add_argument("--compile", action="store_true", help="also time the torch.compile variant")
    ap.add_argument("--no-malloc-tune", action="store_true", help="leave glibc malloc as it is")
    ap.add_argument("--fresh", action="store_true", help="do not resume an interrupted run")
    ap.add_argument("--quick", action="store_true", help="batch 1 and 2, 1 frame, 1 repeat")
    ap.add_argument(
        "--out", default=None, help="JSON path (default results/rollout_vs_official.json)"
    )
    args = ap.parse_args(argv)
    if args.quick:
        args.settings, args.horizon, args.repeats = "fp32:1,bf16:2", 1, 1
    torch.set_num_threads(args.threads)
    malloc = False if args.no_malloc_tune else tune_malloc()
    settings = []
    for item in args.settings.split(","):
        dt, _, b = item.partition(":")
        if dt not in DTYPES or not b.isdigit() or int(b) < 1:
            ap.error(f"--settings: bad entry {item!r} (dtype:batch, dtype fp32 | bf16)")
        settings.append((dt, int(b)))
    out_path = Path(
        args.out or RESULTS / f"rollout_vs_official{'_quick' if args.quick else ''}.json"
    )

    given = argv if argv is not None else sys.argv[1:]
    command = shlex.join(["python", "benchmarks/rollout_vs_official.py", *given])
    done = [] if args.fresh else resumable_rows(out_path, command)
    official = load_official(args.official) if args.official else None
    torch.manual_seed(0)
    sampo = WorldModel(issue_config()).eval()
    tokenizer = Tokenizer(TokenizerConfig(latent_channels=16)).eval()
    rows = list(done)

    def save(complete: bool) -> dict:
        result = {
            "benchmark": "rollout_vs_official",
            "command": command,
            "complete": complete,
            "machine": machine(),
            "official": str(args.official) if args.official else None,
            "config": "issue 13 (64x64 frames, 16-channel 8x8 latent, scales 1-2-4-8, width 256, "
            "planner 4 / renderer 6 layers, 4 heads, MLP ratio 4, 10 Euler steps, 2 context, "
            "decoded)",
            "malloc_tuned": malloc,
            "repeats": args.repeats,
            "results": rows,
        }
        atomic_write_json(out_path, result)
        return result

    if done:
        print(f"resuming {out_path}: {len(done)} setting(s) done", flush=True)
    print(f"threads {args.threads}, malloc tuned {malloc}, load {load_average()}", flush=True)
    for dt, batch in settings:
        if any(r["dtype"] == dt and r["batch"] == batch for r in done):
            continue
        fns = runners(batch, DTYPES[dt], args.horizon, official, sampo, tokenizer, args.compile)
        warm = {}
        # one untimed rollout of the whole horizon per variant: allocation, kernel choice and
        # compilation for every shape the timed rollouts meet (the planner's cache and the
        # renderer's history grow frame by frame, so a one-frame warm-up leaves later frames'
        # shapes cold: compiled bf16 at batch 1 measured 5.6 against 7.4 frames/s)
        for name, fn in fns.items():
            warm[name] = round(timed(lambda fn=fn: fn(args.horizon))[0], 2)
        walls = {n: [] for n in fns}
        cpus = {n: [] for n in fns}
        loads = []
        for r in range(args.repeats):
            names = list(fns)
            names = names[r % len(names) :] + names[: r % len(names)]  # rotate the order
            for name in names:
                w, c = timed(lambda fn=fns[name]: fn(args.horizon))
                walls[name].append(round(w, 3))
                cpus[name].append(round(c, 3))
            loads.append(load_average())
        frames = batch * args.horizon
        row = {"dtype": dt, "batch": batch, "horizon": args.horizon, "load_average": loads,
               "warmup_s": warm, "variants": {}}  # fmt: skip
        for name in fns:
            mw, mc = median(walls[name]), median(cpus[name])
            row["variants"][name] = {
                "wall_s": walls[name], "cpu_s": cpus[name],
                "frames_per_s_wall": round(frames / mw, 3),
                "frames_per_s_cpu": round(frames / mc, 3),
            }  # fmt: skip
        if official is not None:
            base = row["variants"]["official"]
            for v in row["variants"].values():
                v["vs_official_wall"] = round(v["frames_per_s_wall"] / base["frames_per_s_wall"], 2)
                v["vs_official_cpu"] = round(v["frames_per_s_cpu"] / base["frames_per_s_cpu"], 2)
        rows.append(row)
        for name, v in row["variants"].items():
            ratio = (
                f"  x{v['vs_official_wall']:.2f} / x{v['vs_official_cpu']:.2f} of official"
                if official
                else ""
            )
            fps = f"{v['frames_per_s_wall']:8.2f} frames/s wall {v['frames_per_s_cpu']:8.2f} cpu"
            print(f"{dt} batch {batch:3d} {name:10s} {fps}{ratio}  (load {loads[-1]})", flush=True)
        save(False)

    result = save(True)
    print(f"wrote {out_path}")
    return result


if __name__ == "__main__":
    main()
