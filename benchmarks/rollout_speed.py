"""Benchmark: rollout speed of the world model (Algorithm 2), model FLOPs and the fraction of the
measured matmul peak, with random weights.

Two settings, in float32 and bf16, for each inference path (``reference``: ``fast=False``;
``fast``: the default; ``unpacked``: the default without scale packing, one scale at a time;
``fused``: bf16 with the GELU in its matmul and fused attention; ``compiled`` with
``--compile``):

- video: batch 1, ``--context`` frames encoded by the tokenizer, a ``--horizon`` step rollout,
  decoded to frames (generated frames/s);
- mpc: ``--candidates`` action sequences sharing one context (encoded and planned once), a
  ``--mpc-horizon`` step rollout in latent space (imagined frames/s).

Model FLOPs per frame are counted (torch's FLOP counter, matmuls and convolutions) on the
reference path: the marginal cost of one more generated frame (planner step + renderer ODE), and
the decoder's cost per decoded frame. The matmul peak is the best FLOP/s of a square matmul
measured in the same process around the runs; the fraction is model FLOP/s over that peak of
the same dtype. Figures are medians over ``--repeats`` interleaved runs, by wall clock and by
process CPU time, with the load average beside them (the machine is shared).

    python benchmarks/rollout_speed.py --issue13 --threads 1       # the configuration of issue 13
    python benchmarks/rollout_speed.py                             # the pusht-quick preset
    python benchmarks/rollout_speed.py --quick                     # seconds: does it run?
    python benchmarks/rollout_speed.py --model DIR --ode-steps 2,2,2,2  # a saved model, 2 steps

Writes benchmarks/results/rollout_speed.json (``--out``) atomically.
"""

from __future__ import annotations

import argparse
import shlex
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).parent))
from speed_common import (  # noqa: E402
    count_flops,
    issue_config,
    load_average,
    machine,
    matmul_peak,
    median,
    resumable_rows,
    timed,
    tune_malloc,
)

from sampo.core.config import load_config  # noqa: E402
from sampo.core.io import atomic_write_json  # noqa: E402
from sampo.tokenizer.autoencoder import Tokenizer  # noqa: E402
from sampo.tokenizer.config import TokenizerConfig  # noqa: E402
from sampo.world import (  # noqa: E402
    WorldModel,
    WorldModelConfig,
    fast_bf16_available,
    load_tokenizer,
)
from sampo.world.persist import apply_inference_overrides  # noqa: E402

RESULTS = Path(__file__).parent / "results"
PATHS = {
    "reference": dict(fast=False),
    "fast": dict(fast=True),
    "unpacked": dict(fast=True, pack=False),  # fast, one scale at a time (scale_packing)
    "fused": dict(fast=True, fused=True),
    "compiled": dict(fast=True, compile=True, fused=True),
}


def model_flops(model, tokenizer, context: int) -> dict:
    """FLOPs of one more generated frame (batch 1) and of decoding one frame."""
    cfg = model.cfg
    z = [torch.randn(1, context, cfg.latent_channels, s, s) for s in cfg.scales]
    acts = torch.zeros(1, 2, cfg.action_dim)
    ctx_act = torch.zeros(1, context - 1, cfg.action_dim)

    def run(h):
        return lambda: model.rollout(z, acts[:, :h], context_actions=ctx_act, dtype="float32",
                                     decode=False, fast=False, seed=0)  # fmt: skip

    frame = count_flops(run(2)) - count_flops(run(1))
    f0 = torch.randn(1, cfg.latent_channels, cfg.scales[-1], cfg.scales[-1])
    decode = count_flops(lambda: tokenizer.decode(f0))
    return {"per_generated_frame": frame, "per_decoded_frame": decode}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="pusht-quick", help="preset with a 'model' section")
    ap.add_argument("--issue13", action="store_true", help="the configuration of issue 13")
    ap.add_argument("--model", metavar="DIR", help="a saved world model (its weights, config and "
                    "tokenizer) instead of a preset")  # fmt: skip
    ap.add_argument("--ode-steps", metavar="N,N,..", help="Euler steps per scale (default: the "
                    "model's ode_steps)")  # fmt: skip
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads (OMP)")
    ap.add_argument("--dtypes", default="float32,bfloat16", help="comma list of float32, bfloat16")
    ap.add_argument("--paths", default="reference,fast,fused", help="inference paths to time")
    ap.add_argument("--compile", action="store_true", help="also time the compiled path")
    ap.add_argument("--settings", default="video,mpc", help="comma list of video, mpc")
    ap.add_argument("--context", type=int, default=2, help="context frames")
    ap.add_argument("--horizon", type=int, default=8, help="steps of the batch-1 rollout")
    ap.add_argument("--candidates", type=int, default=200, help="MPC candidates per context")
    ap.add_argument("--mpc-horizon", type=int, default=8, help="steps of the MPC rollout")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs (the median is reported)")
    ap.add_argument("--no-malloc-tune", action="store_true", help="leave glibc malloc as it is")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--fresh", action="store_true", help="do not resume an interrupted run")
    ap.add_argument("--quick", action="store_true", help="2 steps, 8 candidates, 1 repeat")
    ap.add_argument("--out", default=None, help="JSON path (default results/rollout_speed.json)")
    args = ap.parse_args(argv)
    if args.quick:
        args.horizon, args.candidates, args.mpc_horizon, args.repeats = 2, 8, 2, 1
    if min(args.context, args.horizon, args.mpc_horizon, args.candidates, args.repeats) < 1:
        ap.error("--context, --horizon, --mpc-horizon, --candidates and --repeats must be >= 1")
    dtypes = [d.strip() for d in args.dtypes.split(",") if d.strip()]
    if not dtypes or any(d not in ("float32", "bfloat16") for d in dtypes):
        ap.error(f"--dtypes: {args.dtypes!r} (a comma list of float32, bfloat16)")
    paths = [p.strip() for p in args.paths.split(",") if p.strip()]
    settings_wanted = [s.strip() for s in args.settings.split(",") if s.strip()]
    if not settings_wanted or any(s not in ("video", "mpc") for s in settings_wanted):
        ap.error(f"--settings: {args.settings!r} (a comma list of video, mpc)")
    if args.compile:
        paths.append("compiled")
    if not paths or any(p not in PATHS for p in paths):
        ap.error(f"--paths: {args.paths!r} (a comma list of {', '.join(PATHS)})")
    if args.model and args.issue13:
        ap.error("--model and --issue13 exclude each other")
    name = "rollout_speed" + ("_issue13" if args.issue13 else "") + ("_quick" if args.quick else "")
    out_path = Path(args.out or RESULTS / f"{name}.json")

    given = argv if argv is not None else sys.argv[1:]
    command = shlex.join(["python", "benchmarks/rollout_speed.py", *given])
    done = [] if args.fresh else resumable_rows(out_path, command)
    torch.set_num_threads(args.threads)
    malloc = False if args.no_malloc_tune else tune_malloc()
    torch.manual_seed(args.seed)
    if args.model:
        model = WorldModel.from_pretrained(args.model).eval()
        tokenizer, cfg = load_tokenizer(args.model).eval(), model.cfg
    else:
        if args.issue13:
            cfg = issue_config()
        else:
            cfg = load_config(WorldModelConfig, preset=args.preset, section="model")
        model = WorldModel(cfg).eval()
        tokenizer = Tokenizer(TokenizerConfig(latent_channels=cfg.latent_channels)).eval()
    if args.ode_steps:
        try:
            apply_inference_overrides(model, [f"model.ode_steps=[{args.ode_steps}]"])
        except ValueError as exc:
            ap.error(f"--ode-steps: {exc}")
    if tuple(tokenizer.scales) != tuple(cfg.scales):
        raise SystemExit(f"tokenizer scales {tokenizer.scales} != model scales {cfg.scales}")
    flops = model_flops(model, tokenizer, args.context)
    # the peaks of the timed dtypes only: bf16 emulated (no AMX / AVX512-BF16) takes minutes
    peaks = {d: [matmul_peak(getattr(torch, d))] for d in dtypes}
    label = "issue 13 config" if args.issue13 else (args.model or args.preset)
    print(f"{label}, ode_steps {list(cfg.ode_steps)}, {args.threads} thread(s), "
          f"malloc tuned {malloc}, {flops['per_generated_frame'] / 1e9:.2f} GFLOP per generated "
          f"frame, load {load_average()}", flush=True)  # fmt: skip

    g = torch.Generator().manual_seed(args.seed)
    size = tokenizer.cfg.image_size
    frames = torch.randint(0, 256, (1, args.context, size, size, 3), dtype=torch.uint8, generator=g)
    ctx_act = torch.rand(1, args.context - 1, cfg.action_dim, generator=g) * 2 - 1
    settings = [("video", 1, args.horizon, True), ("mpc", args.candidates, args.mpc_horizon, False)]
    settings = [x for x in settings if x[0] in settings_wanted]
    rows = list(done)

    def save(complete: bool, peak=None) -> dict:
        result = {
            "benchmark": "rollout_speed",
            "command": command,
            "complete": complete,
            "quick": args.quick,
            "machine": machine(),
            "fast_bf16": fast_bf16_available(torch.device("cpu")),
            "malloc_tuned": malloc,
            "config": "issue13" if args.issue13 else (args.model or args.preset),
            "model_parameters": sum(p.numel() for p in model.parameters()),
            "ode_steps": list(cfg.ode_steps),
            "ode_solver": cfg.ode_solver,
            "model_flops": flops,
            "matmul_peak_flops": peak,
            "repeats": args.repeats,
            "results": rows,
        }
        atomic_write_json(out_path, result)
        return result

    if done:
        print(f"resuming {out_path}: {len(done)} row(s) done", flush=True)
    for dtype in dtypes:
        for setting, batch, horizon, decode in settings:
            plan = torch.rand(batch, horizon, cfg.action_dim, generator=g) * 2 - 1
            if any(r["dtype"] == dtype and r["setting"] == setting for r in done):
                continue
            use = [p for p in paths if dtype == "bfloat16" or p not in ("fused", "compiled")]
            if dtype == "float32" and "compiled" in paths:
                use.append("compiled")

            def run(p, h, plan=plan, decode=decode, dtype=dtype):
                kw = dict(PATHS[p], fused=PATHS[p].get("fused", False) and dtype == "bfloat16")
                return model.rollout(frames, plan[:, :h], context_actions=ctx_act,
                                     tokenizer=tokenizer, dtype=dtype, decode=decode,
                                     seed=args.seed, **kw)  # fmt: skip

            # untimed: the whole horizon, so every shape of the timed runs is warm (a one-frame
            # warm-up leaves the growing planner cache's shapes cold; see rollout_vs_official.py)
            warm = {p: round(timed(lambda p=p, h=horizon: run(p, h))[0], 2) for p in use}
            walls, cpus, loads = {p: [] for p in use}, {p: [] for p in use}, []
            for r in range(args.repeats):
                for p in use[r % len(use) :] + use[: r % len(use)]:
                    w, c = timed(lambda p=p, h=horizon: run(p, h))
                    walls[p].append(round(w, 3))
                    cpus[p].append(round(c, 3))
                loads.append(load_average())
            n = batch * horizon
            work = n * flops["per_generated_frame"] + (
                n * flops["per_decoded_frame"] if decode else 0
            )
            for p in use:
                mw, mc = median(walls[p]), median(cpus[p])
                rows.append({
                    "setting": setting, "dtype": dtype, "path": p, "batch": batch,
                    "context": args.context, "horizon": horizon, "decode": decode,
                    "wall_s": walls[p], "cpu_s": cpus[p], "warmup_s": warm[p],
                    "frames_per_s_wall": round(n / mw, 2), "frames_per_s_cpu": round(n / mc, 2),
                    "model_gflops_per_s_wall": round(work / mw / 1e9, 1),
                    "model_gflops_per_s_cpu": round(work / mc / 1e9, 1),
                    "load_average": loads,
                })  # fmt: skip
                rr = rows[-1]
                fw, fc = rr["frames_per_s_wall"], rr["frames_per_s_cpu"]
                fps = f"{fw:8.2f} frames/s wall {fc:8.2f} cpu"
                print(f"{setting:5s} {dtype:8s} {p:9s} batch {batch:3d} H {horizon:2d} {fps}  "
                      f"{rr['model_gflops_per_s_cpu']:7.1f} GFLOP/s cpu  (load {loads[-1]})",
                      flush=True)  # fmt: skip
            save(False)
    for d in peaks:
        peaks[d].append(matmul_peak(getattr(torch, d)))
    peak = {d: {k: max(p[k] for p in peaks[d]) for k in ("wall_flops", "cpu_flops")} for d in peaks}
    for rr in rows:
        pk = peak[rr["dtype"]]
        rr["fraction_of_peak_wall"] = round(
            rr["model_gflops_per_s_wall"] * 1e9 / pk["wall_flops"], 3
        )
        rr["fraction_of_peak_cpu"] = round(rr["model_gflops_per_s_cpu"] * 1e9 / pk["cpu_flops"], 3)
    for d, pk in peak.items():
        print(f"matmul peak {d}: {pk['wall_flops'] / 1e9:.0f} GFLOP/s wall, "
              f"{pk['cpu_flops'] / 1e9:.0f} cpu")  # fmt: skip

    result = save(True, peak)
    print(f"wrote {out_path}")
    return result


if __name__ == "__main__":
    main()
