#!/usr/bin/env python
"""Pack a finished `sampo quickstart` run into the package as the shipped model, with its card.

    python scripts/ship_pretrained.py RUN [--name pusht] [--commit SHA] [--command "..."]
    python scripts/ship_pretrained.py RUN --eval EVAL [--steer STEER.json] [--data DIR] ...

RUN is the quickstart's output folder (finished: RUN/eval/metrics.json exists), or, with
`--eval`, a fine-tune (`sampo train --init MODEL --out RUN`) evaluated by `sampo eval RUN/model
--out EVAL`; its card keeps the provenance of the shipped model the fine-tune started from and
lists the fine-tuning stages (sampo.apps.ship_finetune). Writes
src/sampo/pretrained_models/NAME/ (see sampo.apps.ship): float16 weight matrices, xz-compressed,
card.json and MODEL_CARD.md with the float32 / float16 checks side by side. `--commit` defaults
to the HEAD of `--source` (the checkout that ran the quickstart), else of this checkout.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path


def git_head(path: Path) -> str | None:
    try:
        out = subprocess.run(["git", "-C", str(path), "rev-parse", "HEAD"], capture_output=True,
                             text=True, check=True)  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return None
    return out.stdout.strip() or None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("run", metavar="RUN",
                   help="a finished quickstart folder, or a fine-tune (--eval)")  # fmt: skip
    p.add_argument("--name", default="pusht", help="shipped model name (default: pusht)")
    p.add_argument("--source", metavar="DIR", help="checkout that ran the quickstart")
    p.add_argument("--commit", help="commit the run was trained at (default: --source's HEAD)")
    p.add_argument("--command", help="command that trained it (default: sampo quickstart "
                   "--out RUN; a fine-tune's: its stages' sampo train --init ...)")  # fmt: skip
    p.add_argument("--note", help="a remark for the card (e.g. how the preset was changed)")
    p.add_argument("--eval", metavar="DIR", help="RUN is a fine-tune; DIR: its sampo eval")
    p.add_argument("--steer", metavar="JSON", help="benchmarks/steer_from_rest.py's result")
    p.add_argument("--data", metavar="DIR", help="fine-tune's store (default: the eval's)")
    p.add_argument("--clips", type=int, default=256, help="test windows of the precision check")
    p.add_argument("--replace", action="store_true",
                   help="replace the shipped model even if the run's CF Acc is lower")  # fmt: skip
    p.add_argument(
        "--dest", metavar="DIR", help="folder of shipped models (default: the package's)"
    )
    args = p.parse_args(argv)
    from sampo.apps.ship import ship_run
    from sampo.apps.ship_finetune import ship_finetune

    run = Path(args.run)
    if args.eval is None and (args.steer or args.data):
        p.error("--steer and --data go with --eval (a fine-tune)")
    if args.eval is None and not (run / "eval" / "metrics.json").exists():
        print(f"ship_pretrained: error: {run}/eval/metrics.json: run not finished", file=sys.stderr)
        return 2
    commit = args.commit or git_head(Path(args.source or Path(__file__).parent))
    common = dict(name=args.name, dest_root=args.dest, commit=commit, command=args.command,
                  clips=args.clips, replace=args.replace, note=args.note)  # fmt: skip
    try:
        if args.eval is not None:
            card = ship_finetune(run, args.eval, data=args.data, steer=args.steer, **common)
        else:
            card = ship_run(run, **common)
    except (FileNotFoundError, ValueError) as exc:
        print(f"ship_pretrained: error: {exc}", file=sys.stderr)
        return 2
    print(f"shipped {args.name}: {card['storage']['bytes']} bytes, fingerprint "
          f"{card['fingerprint']['world_model']} / {card['fingerprint']['tokenizer']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
