"""``sampo train``: train the SAMPO++ world model on an episode store; ``sampo distill``: a
few-step student of a trained model's sampler."""

from __future__ import annotations

import argparse
import json

from sampo.cli.common import add_common, add_tokenizer, interrupted_status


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
    p.add_argument(
        "--init",
        metavar="MODEL",
        help="start from the weights of this saved world model, run directory or "
        "pretrained:NAME (fine-tuning; every tensor must match the run's network)",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar (train.progress=false)")
    p.set_defaults(func=cmd_train)

    d = sub.add_parser(
        "distill",
        help="distil a trained world model's sampler into 1 (or a few) Euler steps per scale",
        description="Train a student copy of the world model MODEL (default: the shipped "
        "pusht model) whose renderer reaches, in distill.steps Euler steps per scale "
        "(default 1), the frame the model itself samples with its own model.ode_steps, on "
        "the episode store --data (sampo.world.distill; ours, not in the paper). Planner and "
        "heads stay the model's. Overrides take section.key=value (distill.steps=2, "
        "train.steps=500, train.time_budget_minutes=5). Rerunning the same command resumes. "
        "Writes OUT/model (a world model that every command loads; OUT/model/distilled.json "
        "names its teacher), OUT/metrics.json, OUT/log.jsonl, OUT/checkpoints.",
    )
    d.add_argument(
        "model",
        nargs="?",
        metavar="MODEL",
        help="saved world model, sampo train run or pretrained:NAME (default: the shipped "
        "pusht model)",
    )
    add_common(d)
    d.add_argument(
        "--latents",
        metavar="DIR",
        help="latent cache of the model's tokenizer and --data (else frames are encoded)",
    )
    d.add_argument("--quiet", action="store_true", help="no progress bar (train.progress=false)")
    d.set_defaults(func=cmd_distill)


def cmd_train(args: argparse.Namespace) -> int:
    from sampo.world.train import load_world_config, train_world_model

    cfg = load_world_config(args.preset, args.overrides)
    if args.quiet:
        cfg.train.progress = False
    if any(o.split("=", 1)[0] == "model.action_dim" for o in args.overrides):
        from sampo.data.store import read_meta

        meta = read_meta(args.data)  # the size comes from the data; a different one is a slip
        if not meta.action_free and meta.action_dim != cfg.model.action_dim:
            raise ValueError(
                f"model.action_dim={cfg.model.action_dim}: {args.data} has "
                f"{meta.action_dim}-dimensional actions, and sampo train takes the size from the "
                "data (leave the override out)"
            )
    init = None
    if args.init:
        from sampo.control.pretrained import CARD_FILE, load_shipped, resolve_checkpoint
        from sampo.world.persist import model_dir

        init = model_dir(resolve_checkpoint(args.init))
        if (init / CARD_FILE).is_file():  # a shipped model: its weights must match its card
            load_shipped(init)
    result = train_world_model(
        args.data, args.out, args.tokenizer, cfg, cache=args.cache, init=init
    )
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
    if result.status == "interrupted":
        return interrupted_status(result)
    return 0 if result.status == "completed" else 1


def cmd_distill(args: argparse.Namespace) -> int:
    from sampo.control.pretrained import resolve_checkpoint
    from sampo.world.distill_run import distill_world_model, load_distill_config

    overrides = list(args.overrides)
    if args.model is not None and "=" in args.model:  # an override, not MODEL
        overrides.insert(0, args.model)
        args.model = None
    cfg = load_distill_config(args.preset, overrides)
    if args.quiet:
        cfg.train.progress = False
    model = resolve_checkpoint(args.model)
    result = distill_world_model(model, args.data, args.out, cfg, cache=args.latents)
    print(json.dumps({"status": result.status, "step": result.step,
                      "final_loss": result.final_loss, "eval": result.eval}, indent=2))  # fmt: skip
    if result.status == "interrupted":
        return interrupted_status(result)
    return 0 if result.status == "completed" else 1
