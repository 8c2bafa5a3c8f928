"""Benchmark: the compiled rollout (``fused=True, compile=True``, bf16) with and without inductor's
C++ wrapper, or with ``max_autotune``'s C++ GEMM templates; the issue-13 configuration, random
weights. One setting per process (inductor's options apply when a graph is compiled):

    python benchmarks/compiled_wrapper.py --batch 1 --horizon 8 --wrapper python
    python benchmarks/compiled_wrapper.py --batch 1 --horizon 8 --wrapper auto   # the library's
    python benchmarks/compiled_wrapper.py --batch 200 --horizon 1 --max-autotune

``--wrapper auto`` is the library's rule (C++ wrapper up to
``sampo.world.compiled_net.CPP_WRAPPER_MAX_BATCH`` rows), ``python`` / ``cpp`` force one. Batch 1
decodes its frames (the video setting), larger batches stay in latent space (the MPC setting).
Prints frames/s by wall clock and by process CPU time per repeat; appends a row to ``--out``.
"""

from __future__ import annotations

import argparse
import shlex
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import (  # noqa: E402
    issue_rollout_inputs,
    load_average,
    machine,
    timed,
    tune_malloc,
)

import sampo.world.compiled_net as compiled_net  # noqa: E402
from sampo.core.io import atomic_write_json, read_json  # noqa: E402


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--batch", type=int, default=1)
    ap.add_argument("--horizon", type=int, default=8)
    ap.add_argument("--wrapper", choices=("auto", "python", "cpp"), default="auto")
    ap.add_argument("--max-autotune", action="store_true", help="C++ GEMM templates")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results/compiled_wrapper.json"))
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    tune_malloc()
    import torch._inductor.config as inductor_config

    if args.wrapper != "auto":
        compiled_net.CPP_WRAPPER_MAX_BATCH = 10**9 if args.wrapper == "cpp" else 0
    if args.max_autotune:
        inductor_config.max_autotune = True
        inductor_config.max_autotune_gemm_backends = "CPP,ATEN"
    model, tok, frames, ctx, plan = issue_rollout_inputs(args.batch, args.horizon)
    decode = args.batch == 1

    def run(h):
        return model.rollout(frames, plan[:, :h], context_actions=ctx, tokenizer=tok,
                             dtype="bfloat16", decode=decode, seed=0, fast=True, fused=True,
                             compile=True)  # fmt: skip

    t0 = time.time()
    run(1)
    run(args.horizon)
    first = time.time() - t0
    res = [timed(lambda: run(args.horizon)) for _ in range(args.repeats)]
    n = args.batch * args.horizon
    row = {
        "command": shlex.join(["python", "benchmarks/compiled_wrapper.py",
                               *(argv if argv is not None else sys.argv[1:])]),  # fmt: skip
        "batch": args.batch, "horizon": args.horizon, "decode": decode,
        "wrapper": args.wrapper, "max_autotune": args.max_autotune, "threads": args.threads,
        "first_calls_s": round(first, 1),
        "frames_per_s_wall": [round(n / w, 2) for w, _ in res],
        "frames_per_s_cpu": [round(n / c, 2) for _, c in res],
        "load_average": load_average(),
    }  # fmt: skip
    print(row, flush=True)
    out = Path(args.out)
    empty = {"machine": machine(), "rows": []}
    doc = read_json(out, "benchmark results") if out.exists() else empty
    doc["rows"].append(row)
    atomic_write_json(out, doc)
    return row


if __name__ == "__main__":
    main()
