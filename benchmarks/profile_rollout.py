"""Profile: where the time of one rollout goes (torch.profiler, CPU), at the configuration of
issue 13 with random weights.

One warm-up rollout of the whole horizon, then ``--horizon`` frames profiled on ``--threads``
threads; prints the operators by self CPU time and the share of the total, with the load
average, and writes them as JSON (``--out``, default benchmarks/results/profile_rollout.json).

    python benchmarks/profile_rollout.py --dtype bfloat16 --batch 32 --horizon 2   # docs/speed.md
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import torch
from torch.profiler import ProfilerActivity, profile

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import issue_rollout_inputs, load_average, machine, tune_malloc  # noqa: E402

from sampo.core.io import atomic_write_json  # noqa: E402

RESULTS = Path(__file__).parent / "results"


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dtype", default="bfloat16", choices=["float32", "bfloat16"])
    ap.add_argument("--batch", type=int, default=32, help="candidates sharing one context")
    ap.add_argument("--horizon", type=int, default=2, help="profiled frames")
    ap.add_argument("--path", default="fast", choices=["reference", "fast", "fused", "compiled"],
                    help="compiled: fused, through torch.compile (warm-up compiles)")  # fmt: skip
    ap.add_argument("--no-decode", action="store_true", help="latents only (as MPC)")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (OMP)")
    ap.add_argument("--top", type=int, default=15, help="operators to print")
    ap.add_argument("--out", default=None, help="JSON path")
    args = ap.parse_args(argv)
    if min(args.batch, args.horizon, args.threads, args.top) < 1:
        ap.error("--batch, --horizon, --threads and --top must be >= 1")
    given = argv if argv is not None else sys.argv[1:]
    command = shlex.join(["python", "benchmarks/profile_rollout.py", *given])
    torch.set_num_threads(args.threads)
    malloc = tune_malloc()
    model, tokenizer, frames, ctx_act, plan = issue_rollout_inputs(args.batch, args.horizon)
    kw = dict(fast=args.path != "reference", fused=args.path in ("fused", "compiled"),
              compile=args.path == "compiled")  # fmt: skip

    def run(h):
        return model.rollout(frames, plan[:, :h], context_actions=ctx_act, tokenizer=tokenizer,
                             dtype=args.dtype, decode=not args.no_decode, seed=0, **kw)  # fmt: skip

    run(args.horizon)  # the whole horizon: every shape the profiled rollout meets (compiled too)
    load = load_average()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        run(args.horizon)
    events = sorted(prof.key_averages(), key=lambda e: e.self_cpu_time_total, reverse=True)
    total = sum(e.self_cpu_time_total for e in events)
    rows = [
        {"op": e.key, "calls": e.count, "self_cpu_s": round(e.self_cpu_time_total / 1e6, 3),
         "share": round(e.self_cpu_time_total / total, 3)}
        for e in events[: args.top]
    ]  # fmt: skip
    print(f"{args.path} {args.dtype} batch {args.batch} x {args.horizon} frames, "
          f"{args.threads} thread(s), {total / 1e6:.2f} s self CPU, load {load}")  # fmt: skip
    for r in rows:
        print(f"{r['share'] * 100:5.1f} %  {r['self_cpu_s']:7.3f} s  {r['calls']:7d}  {r['op']}")
    result = {
        "benchmark": "profile_rollout", "command": command, "machine": machine(),
        "malloc_tuned": malloc, "config": "issue13", "dtype": args.dtype, "batch": args.batch,
        "horizon": args.horizon, "path": args.path, "decode": not args.no_decode,
        "load_average": load, "self_cpu_s_total": round(total / 1e6, 3), "top": rows,
    }  # fmt: skip
    out = Path(args.out or RESULTS / "profile_rollout.json")
    atomic_write_json(out, result)
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
