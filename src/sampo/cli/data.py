"""Data commands: ``sampo collect pusht`` and ``sampo info``."""

from __future__ import annotations

import argparse
import json

from sampo.cli.common import add_common
from sampo.core.config import load_config
from sampo.data.pusht import CollectConfig, collect_pusht
from sampo.data.store import EpisodeStore
from sampo.data.summary import dataset_summary, format_summary


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "collect",
        help="collect a dataset from a real simulator",
        description="Drive a simulator with mixed behaviour policies and store the episodes. "
        "Rerunning the same command resumes an interrupted collection. Writes DIR/meta.json, "
        "DIR/episodes/ and DIR/summary.json.",
    )
    p.add_argument("env", choices=["pusht"], help="simulator to collect from")
    p.add_argument("--episodes", type=int, help="number of episodes (default 200)")
    p.add_argument("--steps", type=int, help="actions per episode (default 100)")
    p.add_argument("--seed", type=int, help="dataset seed (default 0)")
    p.add_argument("--workers", type=int, help="worker processes (default 2; 0 = in-process)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_common(p, data=False)
    p.set_defaults(func=cmd_collect)

    p = sub.add_parser(
        "info",
        help="print a dataset summary",
        description="Summarise an episode store: episodes, frames, actions, no-op, rewards.",
    )
    p.add_argument("dir", metavar="DIR", help="episode store")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--verify", action="store_true", help="also check every file's sha256")
    p.add_argument("--skip-bad", action="store_true", help="skip corrupt episodes, report them")
    p.set_defaults(func=cmd_info)


def collect_config_from_args(args: argparse.Namespace) -> CollectConfig:
    overrides = list(args.overrides)
    for key in ("episodes", "steps", "seed", "workers"):
        value = getattr(args, key)
        if value is not None:
            overrides.append(f"{key}={value}")
    section = "collect" if args.preset else None
    return load_config(CollectConfig, preset=args.preset, overrides=overrides, section=section)


def cmd_collect(args: argparse.Namespace) -> int:
    cfg = collect_config_from_args(args)
    summary = collect_pusht(args.out, cfg, progress=not args.quiet)
    print(format_summary(summary))
    return 0


def cmd_info(args: argparse.Namespace) -> int:
    store = EpisodeStore.open(args.dir, skip_bad=args.skip_bad, verify=args.verify)
    summary = dataset_summary(store)
    if args.skip_bad:
        summary["skipped"] = store.skipped
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(format_summary(summary))
    return 0
