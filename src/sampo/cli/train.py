"""``sampo train``: train the SAMPO++ world model on an episode store."""

from __future__ import annotations

import argparse
import json

from sampo.cli.common import add_common, add_tokenizer, require


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "train",
        help="train the world model on an episode store (frozen tokenizer)",
        description="Train the SAMPO++ world model (planner, scale-wise flow renderer, ACVF, "
        "PC-RoPE; loss eq. 24) on --data with the frozen tokenizer --tokenizer, into the run "
        "directory --out. Overrides take section.key=value (model.planner=single, "
        "train.steps=500, data.horizon=8). Rerunning the same command resumes from the last "
        "checkpoint (train.resume=auto). Runs unchanged under `torchrun --nproc_per_node N` or "
        "`accelerate launch`. Writes OUT/model (the trained world model, tokenizer bundled), "
        "OUT/metrics.json, OUT/log.jsonl, OUT/tensorboard, OUT/checkpoints.",
    )
    add_common(p)
    add_tokenizer(p)
    p.add_argument(
        "--cache",
        metavar="DIR",
        help="latent cache from `sampo encode` (else frames are encoded on the fly)",
    )
    p.set_defaults(func=cmd_train)


def cmd_train(args: argparse.Namespace) -> int:
    from sampo.world.train import load_world_config, train_world_model

    require(args, "data", "out")
    cfg = load_world_config(args.preset, args.overrides)
    result = train_world_model(args.data, args.out, args.tokenizer, cfg, cache=args.cache)
    print(
        json.dumps(
            {
                "status": result.status,
                "step": result.step,
                "final_loss": result.final_loss,
                "eval": result.eval,
                "clips_per_s": result.clips_per_s,
            },
            indent=2,
        )
    )
    return 0 if result.status in ("completed", "interrupted") else 1
