"""A few bf16 training steps and a rollout of the BAIR preset on a CUDA GPU, with throughput.

    python benchmarks/cuda_bair.py                 # on the first CUDA device
    python benchmarks/cuda_bair.py --device cpu --batch-size 1 --steps 1 --horizon 2   # smoke

Random latents and actions of the BAIR geometry (64x64 frames -> 8x8x16 base latent, 4-d
actions, windows of 1 + 15 frames) stand in for data: speed does not depend on what the frames
show. Prints clips/s of training (forward + backward + AdamW step under bf16 autocast, the
engine's precision) and imagined frames/s of the rollout (Algorithm 2, latents only), and writes
them to benchmarks/results/cuda_bair.json. Exits with status 2 and a message where CUDA is
requested but absent.
"""

from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import torch

from sampo.core.io import atomic_write_text
from sampo.tokenizer.pyramid import build_pyramid
from sampo.world import WorldModel
from sampo.world.train import load_world_config


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--preset", default="bair-64")
    ap.add_argument("--batch-size", type=int, default=0, help="0: the preset's train.batch_size")
    ap.add_argument("--steps", type=int, default=10, help="timed training steps (after 2 warm-up)")
    ap.add_argument("--candidates", type=int, default=64, help="rollout batch (MPC candidates)")
    ap.add_argument("--horizon", type=int, default=15)
    ap.add_argument("--out", default="benchmarks/results/cuda_bair.json")
    args = ap.parse_args(argv)

    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print("cuda_bair: no CUDA device is visible here; run it on a GPU machine", file=sys.stderr)
        return 2
    cfg = load_world_config(args.preset)
    mcfg, tcfg, dcfg = cfg.model, cfg.train, cfg.data
    b = args.batch_size or tcfg.batch_size
    length = dcfg.context + dcfg.horizon
    side, c = mcfg.scales[-1], mcfg.latent_channels
    torch.manual_seed(0)
    model = WorldModel(mcfg).to(device)
    opt = torch.optim.AdamW(
        model.parameters(), lr=tcfg.lr, betas=tuple(tcfg.betas), weight_decay=tcfg.weight_decay
    )
    f0 = torch.randn(b, length, c, side, side, device=device)
    lat = build_pyramid(f0, list(mcfg.scales))
    act = torch.rand(b, length - 1, mcfg.action_dim, device=device) * 2 - 1
    amp = torch.autocast(device.type, dtype=torch.bfloat16)

    def train_step() -> None:
        with amp:
            loss, _ = model.loss(lat, act)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), tcfg.grad_clip)
        opt.step()

    for _ in range(min(2, args.steps)):
        train_step()
    _sync(device)
    t0 = time.perf_counter()
    for _ in range(args.steps):
        train_step()
    _sync(device)
    train_s = time.perf_counter() - t0

    ctx = [z[:1, : dcfg.context] for z in lat]
    plans = torch.rand(args.candidates, args.horizon, mcfg.action_dim, device=device) * 2 - 1
    kw = dict(context_actions=act[:1, : dcfg.context - 1] if dcfg.context > 1 else None)
    model.rollout(ctx, plans[:, :1], seed=0, decode=False, dtype="bfloat16", **kw)  # warm-up
    _sync(device)
    t0 = time.perf_counter()
    model.rollout(ctx, plans, seed=0, decode=False, dtype="bfloat16", **kw)
    _sync(device)
    roll_s = time.perf_counter() - t0

    result = {
        "command": "python "
        + " ".join([sys.argv[0], *(argv if argv is not None else sys.argv[1:])]),
        "device": torch.cuda.get_device_name(device)
        if device.type == "cuda"
        else platform.processor(),
        "torch": torch.__version__,
        "preset": args.preset,
        "params_millions": sum(p.numel() for p in model.parameters()) / 1e6,
        "train_batch": b,
        "train_window": length,
        "train_steps_timed": args.steps,
        "train_clips_per_s": b * args.steps / train_s,
        "train_seconds_per_step": train_s / args.steps,
        "rollout_candidates": args.candidates,
        "rollout_horizon": args.horizon,
        "rollout_imagined_frames_per_s": args.candidates * args.horizon / roll_s,
    }
    if device.type == "cuda":
        result["max_memory_gib"] = torch.cuda.max_memory_allocated(device) / 2**30
    for k, v in result.items():
        print(f"{k:32s} {v:.4g}" if isinstance(v, float) else f"{k:32s} {v}")
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
