"""Tokenizer commands: ``sampo train-tokenizer`` and ``sampo encode`` (the latent cache)."""

from __future__ import annotations

import argparse
import sys

from sampo.cli.common import add_common, add_tokenizer, interrupted_status
from sampo.core.config import load_config
from sampo.tokenizer.cache import EncodeConfig


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train-tokenizer",
        help="train the continuous pyramidal tokenizer on an episode store",
        description="Train the tokenizer E / D (paper section III-B) on --data into the run "
        "directory --out, with the training engine of `sampo train`: one-cycle AdamW schedule "
        "(finished within train.time_budget_minutes when set), bf16 where supported, "
        "checkpoints in OUT/checkpoints (Ctrl-C or SIGTERM writes one; rerunning the same "
        "command resumes, a finished run returns its metrics, another config in the same --out "
        "is refused), "
        "OUT/log.jsonl and OUT/tensorboard, the frozen tokenizer in OUT/tokenizer, held-out "
        "PSNR / SSIM in OUT/metrics.json. Runs under `torchrun` / `accelerate launch`. "
        "Settings: the 'tokenizer' section of --preset (e.g. pusht-quick), then key=value "
        "overrides: the engine's train.* keys as for `sampo train` (train.steps=2000, "
        "train.batch_size=32, train.lr=2e-3, train.time_budget_minutes=10, "
        "train.num_threads=1), the loss weights (lpips_weight=0), device=cpu and "
        "model.channels=[48,96,128]; see sampo/tokenizer/config.py. model.kind=vq trains the "
        "multi-scale VQ tokenizer of the SAMPO baseline instead (model.codebook_size=512; see "
        "sampo/tokenizer/vq_config.py).",
    )
    add_common(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=cmd_train_tokenizer)

    p = sub.add_parser(
        "encode",
        help="encode every frame of a dataset into a latent cache",
        description="Write the normalised base latent f^0 of every frame of --data (float16, "
        "memory-mapped, one file per episode) to --out, so world-model training never runs the "
        "encoder. The cache records the tokenizer and dataset fingerprints and is refused when "
        "either changes; rerunning rebuilds a stale cache and resumes an interrupted one. The "
        "cache of another dataset directory is refused unless --force.",
    )
    add_common(p)
    add_tokenizer(p)
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--force", action="store_true",
                   help="replace OUT even where it caches another dataset")  # fmt: skip
    p.set_defaults(func=cmd_encode)


def cmd_train_tokenizer(args: argparse.Namespace) -> int:
    from sampo.tokenizer.train import TrainingInterrupted, train_tokenizer
    from sampo.tokenizer.vq_config import load_tokenizer_config  # model.kind=vq: the VQ one

    cfg = load_tokenizer_config(args.preset, args.overrides)
    try:
        m = train_tokenizer(args.data, args.out, cfg, progress=not args.quiet)
    except TrainingInterrupted as exc:
        print(f"sampo train-tokenizer: {exc}", file=sys.stderr)
        return interrupted_status(exc.result)
    print(f"tokenizer  {args.out}/tokenizer  (fingerprint {m['tokenizer_fingerprint']})")
    print(
        f"held-out   PSNR {m['psnr']:.2f} dB  SSIM {m['ssim']:.4f}  on {m['eval_frames']} "
        f"{m['eval_split']} frames"
    )
    print(
        f"trained    {m['steps']} steps in {m['train_seconds'] / 60:.1f} min "
        f"({m['frames_per_second']:.0f} frames/s)"
    )
    return 0


def cmd_encode(args: argparse.Namespace) -> int:
    import torch

    from sampo.data.store import EpisodeStore
    from sampo.tokenizer.autoencoder import Tokenizer
    from sampo.tokenizer.cache import encode_dataset

    section = "encode" if args.preset else None
    cfg = load_config(EncodeConfig, preset=args.preset, overrides=args.overrides, section=section)
    tokenizer = Tokenizer.from_pretrained(args.tokenizer, device=cfg.device)
    store = EpisodeStore.open(args.data)
    with torch.inference_mode():
        cache = encode_dataset(tokenizer, store, args.out, cfg.batch_size,
                               progress=not args.quiet, force=args.force)  # fmt: skip
    h = cache.header
    rate = h.get("frames_per_second")
    print(
        f"latent cache {args.out}: {len(cache)} episodes, {h.get('frames')} frames, "
        f"f0 {tuple(cache.latent_shape)} float16, scales {list(cache.scales)}"
    )
    if rate:
        print(f"encoded in {h['encode_seconds']:.1f} s ({rate:.0f} frames/s)")
    return 0
