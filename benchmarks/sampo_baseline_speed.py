"""Benchmark: the SAMPO baseline against SAMPO++ at the same width and depth (random weights).

Both models come from the ``model`` section of a preset: SAMPO++ as written, SAMPO through
``sampo_config_like`` (the same planner and renderer width / depth / heads, latent geometry and
history). Measured, per model:

- training: clips/s of one optimiser step (loss, backward, AdamW) on random windows of
  ``--context + --horizon`` frames, ``--batch`` clips: SAMPO++'s eq. (24) teacher-forced (its
  rollout-aware batches cost more, see the note in the output), SAMPO's cross-entropy over the
  horizon tokens with motion prompts;
- rollout: frames/s of Algorithm 2 from ``--context`` uint8 frames encoded by a tokenizer (the
  continuous one for SAMPO++, the VQ one for SAMPO: its motion prompts decode the context),
  latent-space output, at batch 1 (``--horizon`` steps) and at ``--candidates`` candidates sharing
  one context (``--mpc-horizon`` steps).

    .venv/bin/python benchmarks/sampo_baseline_speed.py           # full run
    .venv/bin/python benchmarks/sampo_baseline_speed.py --quick   # a few seconds: does it run?

Writes benchmarks/results/sampo_baseline_speed.json (``--out``) atomically, with the command,
torch version, threads, device, the machine's load average and the numbers.
"""

from __future__ import annotations

import argparse
import os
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
from sampo.tokenizer.pyramid import build_pyramid
from sampo.tokenizer.vq import VQTokenizer
from sampo.tokenizer.vq_config import VQTokenizerConfig
from sampo.world import WorldModel, WorldModelConfig
from sampo.world.sampo import SampoModel, sampo_config_like

RESULTS = Path(__file__).parent / "results"


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _timed(fn, repeats: int, warmup: int, device) -> list[float]:
    for _ in range(warmup):
        fn()
    out = []
    for _ in range(repeats):
        _sync(device)
        t0 = time.perf_counter()
        fn()
        _sync(device)
        out.append(time.perf_counter() - t0)
    return out


def _train_step(model, batch_fn, device):
    opt = torch.optim.AdamW(model.parameters(), lr=1e-4)
    model.train()

    def step():
        loss, _ = batch_fn()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    return step


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="pusht-quick", help="preset with a 'model' section")
    ap.add_argument("--device", default="auto", help="auto | cpu | cuda[:i]")
    ap.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    ap.add_argument("--batch", type=int, default=8, help="training clips per step")
    ap.add_argument("--context", type=int, default=2)
    ap.add_argument("--horizon", type=int, default=6, help="training horizon and batch-1 steps")
    ap.add_argument("--candidates", type=int, default=200)
    ap.add_argument("--mpc-horizon", type=int, default=4)
    ap.add_argument("--codebook", type=int, default=512, help="SAMPO codebook size")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--warmup", type=int, default=1)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="tiny sizes: checks that it runs")
    ap.add_argument("--out", default=None)
    args = ap.parse_args(argv)
    if args.quick:
        args.batch, args.horizon, args.candidates, args.mpc_horizon = 2, 2, 8, 2
        args.repeats, args.warmup = 1, 0
    out_path = Path(
        args.out or RESULTS / f"sampo_baseline_speed{'_quick' if args.quick else ''}.json"
    )
    torch.set_num_threads(args.threads)
    device = torch.device(
        ("cuda" if torch.cuda.is_available() else "cpu") if args.device == "auto" else args.device
    )
    load_before = os.getloadavg()

    cfg = load_config(WorldModelConfig, preset=args.preset, section="model")
    cfg.inference_dtype = "float32"
    torch.manual_seed(args.seed)
    models = {
        "sampo++": WorldModel(cfg),
        "sampo": SampoModel(sampo_config_like(cfg, codebook_size=args.codebook)),
    }
    c = cfg.latent_channels
    toks = {
        "sampo++": Tokenizer(TokenizerConfig(latent_channels=c)),
        "sampo": VQTokenizer(VQTokenizerConfig(latent_channels=c, codebook_size=args.codebook)),
    }
    g = torch.Generator().manual_seed(args.seed)
    t = args.context + args.horizon
    f0 = torch.randn(args.batch, t, c, cfg.scales[-1], cfg.scales[-1], generator=g).to(device)
    acts = (torch.rand(args.batch, t - 1, cfg.action_dim, generator=g) * 2 - 1).to(device)
    n_tok = sum(s * s for s in cfg.scales)
    tokens = torch.randint(0, args.codebook, (args.batch, t, n_tok), generator=g).to(device)
    prompts = torch.rand(args.batch, models["sampo"].cfg.motion_points, 7, generator=g).to(device)
    frames = torch.randint(0, 256, (1, args.context, 64, 64, 3), dtype=torch.uint8, generator=g)
    ctx_act = (torch.rand(1, args.context - 1, cfg.action_dim, generator=g) * 2 - 1).to(device)

    rows = []
    for name, model in models.items():
        model.to(device)
        tok = toks[name].to(device).eval()
        if name == "sampo":
            model.codebook.copy_from(tok)
            batch_fn = lambda m=model: m.loss(tokens, acts, prompts, args.context)  # noqa: E731
        else:
            pyr = build_pyramid(f0, cfg.scales)
            batch_fn = lambda m=model, p=pyr: m.loss(p, acts)  # noqa: E731
        times = _timed(_train_step(model, batch_fn, device), args.repeats, args.warmup, device)
        sec = statistics.median(times)
        rows.append({"model": name, "setting": "train", "batch": args.batch, "frames": t,
                     "median_s": round(sec, 4),
                     "clips_per_s": round(args.batch / sec, 2)})  # fmt: skip
        print(f"{name:8s} train   batch {args.batch:4d}  {sec:8.3f} s  "
              f"{args.batch / sec:9.2f} clips/s", flush=True)  # fmt: skip
        model.eval()
        for setting, n, horizon in (("rollout", 1, args.horizon),
                                    ("rollout", args.candidates, args.mpc_horizon)):  # fmt: skip
            plan = (torch.rand(n, horizon, cfg.action_dim, generator=g) * 2 - 1).to(device)

            def roll(m=model, plan=plan, tok=tok):
                m.rollout(frames, plan, context_actions=ctx_act, tokenizer=tok, seed=1,
                          decode=False, dtype="float32")  # fmt: skip

            times = _timed(roll, args.repeats, args.warmup, device)
            sec = statistics.median(times)
            rows.append({"model": name, "setting": setting, "batch": n, "horizon": horizon,
                         "median_s": round(sec, 4),
                         "frames_per_s": round(n * horizon / sec, 2)})  # fmt: skip
            print(f"{name:8s} rollout batch {n:4d} H {horizon:3d}  {sec:8.3f} s  "
                  f"{n * horizon / sec:9.2f} frames/s", flush=True)  # fmt: skip
    result = {
        "benchmark": "sampo_baseline_speed",
        "command": shlex.join(
            [
                "python",
                "benchmarks/sampo_baseline_speed.py",
                *(argv if argv is not None else sys.argv[1:]),
            ]
        ),  # fmt: skip
        "quick": args.quick,
        "torch": torch.__version__,
        "threads": torch.get_num_threads(),
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "processor": platform.processor() or platform.machine(),
        "load_average_before": [round(x, 2) for x in load_before],
        "load_average_after": [round(x, 2) for x in os.getloadavg()],
        "preset": args.preset,
        "parameters": {k: sum(p.numel() for p in m.parameters()) for k, m in models.items()},
        "sampo_config": {
            k: getattr(models["sampo"].cfg, k)
            for k in (
                "planner_dim",
                "planner_depth",
                "renderer_dim",
                "renderer_depth",
                "renderer_history",
                "codebook_size",
                "motion_points",
            )
        },  # fmt: skip
        "sampo_pp_ode_steps": list(cfg.ode_steps),
        "note": "SAMPO++ training is its teacher-forced step (eq. 24 without L_roll); "
        "rollouts in float32, latent output (no decoding of the generated frames)",
        "results": rows,
    }
    atomic_write_json(out_path, result)
    print(f"wrote {out_path}")
    return result


if __name__ == "__main__":
    main()
