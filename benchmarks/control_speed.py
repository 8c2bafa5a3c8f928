"""Benchmark: the learned simulator's speed (sampo.control) for a preset's world model, random
weights (speed does not depend on them), with model FLOP/s as a fraction of this machine's
measured matmul peak.

- env: ``WorldModelVectorEnv`` with N environments (``--envs``, e.g. 1 and 8), one step = one
  batched renderer pass + one planner block per environment + decoding every frame: imagined
  frames/s;
- mpc: one receding-horizon decision of ``sampo.control.mpc.optimize`` with the world-model
  scorer (reward head), every candidate of an iteration in one latent rollout, nothing decoded:
  decisions/s and imagined frames/s of this inner loop, for the CPU defaults (``CPU_DEFAULTS``)
  at the model's ODE steps and at ``--plan-ode-steps``, the same with ``sampo plan``'s default
  shaped objective (the last frame of every candidate decoded and read by the PushT detector),
  and (without ``--quick``) one iteration at VP²'s size (200 x 10).

FLOPs are counted by ``torch.utils.flop_counter`` (matmuls and convolutions) on one timed unit;
the peak is the median of large square matmuls in float32 and bfloat16 on the same threads.
Every row gives its throughput as a fraction of the peak: ``mfu_bf16 = (model FLOPs / s) /
(bf16 matmul peak FLOPs / s)`` (the imagined frames/s and decisions/s of a row share it: both
are the row's FLOPs over its time), and ``mfu`` against the peak of the dtype the model ran in.

    .venv/bin/python benchmarks/control_speed.py            # ~ minutes on 1 CPU thread
    .venv/bin/python benchmarks/control_speed.py --quick    # seconds: does it run?

Writes benchmarks/results/control_speed.json (``--out``) atomically.
"""

from __future__ import annotations

import argparse
import os
import shlex
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.flop_counter import FlopCounterMode

from sampo.control import CPU_DEFAULTS, WorldModelScorer, WorldModelVectorEnv, optimize
from sampo.control.mpc import PlannerConfig
from sampo.control.pusht_score import FrameScore
from sampo.core.config import load_config
from sampo.core.io import atomic_write_json
from sampo.data.actions import ActionNormalizer
from sampo.data.meta import DatasetMeta
from sampo.tokenizer.autoencoder import Tokenizer
from sampo.tokenizer.config import TokenizerConfig
from sampo.world import WorldModel, WorldModelConfig
from sampo.world.rollout import fast_bf16_available

RESULTS = Path(__file__).parent / "results"


def matmul_peak(dtype: torch.dtype, n: int = 1024, repeats: int = 5) -> float:
    """FLOP/s of an (n x n) @ (n x n) matmul, median of ``repeats``."""
    a, b = torch.randn(n, n).to(dtype), torch.randn(n, n).to(dtype)
    torch.matmul(a, b)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        torch.matmul(a, b)
        times.append(time.perf_counter() - t0)
    return 2 * n**3 / statistics.median(times)


def timed(fn, repeats: int) -> tuple[float, int]:
    """(median seconds, FLOPs of one call) of ``fn``."""
    with FlopCounterMode(display=False) as counter:
        fn()
    flops = counter.get_total_flops()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), int(flops)


def pusht_meta(size: int) -> DatasetMeta:
    return DatasetMeta(fps=10.0, image_shape=(size, size, 3), action_dim=2,
                       action_names=["dx", "dy"], action_low=[-40.0, -40.0],
                       action_high=[40.0, 40.0], noop_action=[0.0, 0.0],
                       noop_source="explicit")  # fmt: skip


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="pusht-quick")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--dtype", default="auto", help="auto | float32 | bfloat16 (inference)")
    ap.add_argument("--envs", default="1,8", help="vector-env sizes")
    ap.add_argument("--env-steps", type=int, default=8)
    ap.add_argument("--plan-ode-steps", default="2,2,2,2", help="ODE steps per scale for MPC")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="tiny sizes: checks that it runs")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    dev = torch.device("cpu")
    dtype = args.dtype
    if dtype == "auto":
        dtype = "bfloat16" if fast_bf16_available(dev) else "float32"
    cfg = load_config(WorldModelConfig, preset=args.preset, section="model",
                      overrides=["reward_head=true", f"inference_dtype={dtype}"])  # fmt: skip
    torch.manual_seed(0)
    model = WorldModel(cfg).eval()
    tok = Tokenizer(TokenizerConfig(latent_channels=cfg.latent_channels)).eval()
    size = tok.cfg.image_size
    meta = pusht_meta(size)
    plan_steps = [int(x) for x in args.plan_ode_steps.split(",")]
    envs = [int(x) for x in args.envs.split(",")]
    repeats, env_steps = args.repeats, args.env_steps
    if args.quick:
        envs, env_steps, repeats = [2], 2, 1
    peak = {"float32": matmul_peak(torch.float32), "bfloat16": matmul_peak(torch.bfloat16)}
    print(f"matmul peak: fp32 {peak['float32'] / 1e9:.1f} GFLOP/s, "
          f"bf16 {peak['bfloat16'] / 1e9:.1f} GFLOP/s ({args.threads} thread(s))")  # fmt: skip
    load_before = os.getloadavg()
    rng = np.random.default_rng(0)
    frames = rng.integers(0, 256, (2, size, size, 3), dtype=np.uint8)
    rows = []

    def report(row):
        row["model_flops_per_s"] = round(row["flops"] / row["seconds"])
        row["mfu"] = round(row["flops"] / row["seconds"] / peak[dtype], 4)
        row["mfu_bf16"] = round(row["flops"] / row["seconds"] / peak["bfloat16"], 4)
        rows.append(row)
        print({k: v for k, v in row.items() if k != "flops"}, flush=True)

    with torch.inference_mode():
        for n in envs:
            vec = WorldModelVectorEnv(model, tok, meta, n, max_episode_steps=10**6,
                                      success_threshold=1.0)  # fmt: skip
            vec.reset(seed=0, options={"frames": frames, "actions": np.zeros((1, 2), np.float32)})
            act = rng.uniform(-40, 40, size=(n, 2)).astype(np.float32)
            vec.step(act)  # warm-up
            sec, flops = timed(lambda v=vec, a=act: [v.step(a) for _ in range(env_steps)], repeats)
            report({"setting": "env", "envs": n, "steps": env_steps, "seconds": round(sec, 4),
                    "frames_per_s": round(n * env_steps / sec, 2), "flops": flops})  # fmt: skip
        norm = ActionNormalizer.from_meta(meta)
        plans = [("cpu_defaults", CPU_DEFAULTS, None), ("cpu_defaults", CPU_DEFAULTS, plan_steps),
                 ("cpu_defaults_shaped", CPU_DEFAULTS, plan_steps)]  # fmt: skip
        if not args.quick:
            plans.append(("vp2_one_iteration", PlannerConfig(samples=200, horizon=10,
                                                              iterations=1), None))  # fmt: skip
        else:
            quick = PlannerConfig(samples=4, horizon=2, iterations=1, elites=2)
            plans = [("quick", quick, None), ("quick_shaped", quick, None)]
        for name, pcfg, steps in plans:
            kw = {"objective": "frames", "frame_score": FrameScore()} if "shaped" in name else {}
            scorer = WorldModelScorer(model, tok, norm, steps=steps, **kw)
            scorer.set_context(frames, np.zeros((1, 2), np.float32))
            one = lambda s=scorer, c=pcfg: optimize(s, meta.action_low, meta.action_high, c)  # noqa: E731
            sec, flops = timed(one, 1 if pcfg.samples >= 200 else repeats)
            imagined = pcfg.samples * pcfg.horizon * pcfg.iterations
            report({"setting": f"mpc/{name}", "samples": pcfg.samples, "horizon": pcfg.horizon,
                    "iterations": pcfg.iterations, "replan_every": pcfg.replan_every,
                    "ode_steps": steps or list(cfg.ode_steps), "seconds": round(sec, 4),
                    "decisions_per_s": round(1 / sec, 4),
                    "imagined_frames_per_s": round(imagined / sec, 2), "flops": flops})  # fmt: skip
    result = {
        "benchmark": "control_speed",
        "command": shlex.join(["python", "benchmarks/control_speed.py", *(argv or sys.argv[1:])]),
        "quick": args.quick, "torch": torch.__version__, "threads": args.threads,
        "dtype": dtype, "preset": args.preset,
        "model_parameters": sum(p.numel() for p in model.parameters()),
        "peak_flops": {k: round(v) for k, v in peak.items()}, "results": rows,
        # other work on the machine slows every number: the 1-minute load average before / after
        "load_average": [round(load_before[0], 2), round(os.getloadavg()[0], 2)],
        "cpus": os.cpu_count(),
    }  # fmt: skip
    out = Path(args.out or RESULTS / f"control_speed{'_quick' if args.quick else ''}.json")
    atomic_write_json(out, result)
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()
