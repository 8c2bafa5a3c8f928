"""Benchmark: the compiled rollout (``fused=True, compile=True``, bf16) with dynamo's guards
skipped on warm shapes (the library's way, :mod:`sampo.world.compiled_net`) against full guard
evaluation on every call, interleaved in one process; the issue-13 configuration, random
weights, frames decoded at batch 1 (latents only above it).

    python benchmarks/compiled_guards.py --batch 1 --horizon 8 --threads 1 --repeats 4

Prints frames/s by wall clock per repeat and the median ratio; writes ``--out`` atomically.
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
    issue_rollout_inputs,
    load_average,
    machine,
    median,
    timed,
    tune_malloc,
)

import sampo.world.compiled_net as compiled_net  # noqa: E402
from sampo.core.io import atomic_write_json  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=4)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results/compiled_guards.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    tune_malloc()
    model, tok, frames, ctx, plan = issue_rollout_inputs(args.batch, args.horizon)
    skip = compiled_net._skip_guards

    def run():
        return model.rollout(frames, plan, context_actions=ctx, tokenizer=tok, dtype="bfloat16",
                             decode=args.batch == 1, seed=0, fast=True, fused=True,
                             compile=True)  # fmt: skip

    run()  # compiles every shape of the horizon
    fps = {"skip": [], "full": []}
    for r in range(args.repeats):
        for mode in ("skip", "full") if r % 2 == 0 else ("full", "skip"):
            compiled_net._skip_guards = skip if mode == "skip" else contextlib.nullcontext
            wall, _ = timed(run)
            fps[mode].append(round(args.batch * args.horizon / wall, 2))
    compiled_net._skip_guards = skip
    result = {
        "benchmark": "compiled_guards",
        "command": shlex.join(["python", "benchmarks/compiled_guards.py", *(argv or sys.argv[1:])]),
        "machine": machine(),
        "batch": args.batch, "horizon": args.horizon, "threads": args.threads,
        "frames_per_s_wall": fps,
        "median_ratio": round(median(fps["skip"]) / median(fps["full"]), 3),
        "load_average": load_average(),
    }  # fmt: skip
    print(result, flush=True)
    atomic_write_json(Path(args.out), result)
    return result


if __name__ == "__main__":
    main()
