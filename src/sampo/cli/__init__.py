"""The ``sampo`` command line: a thin layer over the packages; every command is a Python function.

Each command group is a module of this package with ``register(subparsers)``; this file only
gathers them (``COMMAND_MODULES``), and ``common`` holds the shared options. Conventions shared by
all commands: ``--data DIR`` (an episode store), ``--out DIR`` (a run or dataset directory),
``--preset NAME`` (a shipped YAML preset), then ``key=value`` overrides.
"""

from __future__ import annotations

import argparse
import importlib
import sys

from sampo import __version__
from sampo.core.config import ConfigError

# Every command group: a module of this package with ``register(subparsers)``. A group that fails
# to import is an error, never a silently missing command.
COMMAND_MODULES = [
    "data",
    "importers",
    "tokenizer",
    "train",
    "eval",
    "metrics",
    "quickstart",
    "reproduce",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sampo",
        description="SAMPO++ action-controlled world models: data, training, evaluation, control.",
    )
    parser.add_argument("--version", action="version", version=f"sampo {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"sampo.cli.{name}").register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    # key=value overrides may stand anywhere after the command, also after options
    args, extra = parser.parse_known_args(argv)
    stray = [x for x in extra if x.startswith("-") or "=" not in x]
    if stray or (extra and not hasattr(args, "overrides")):
        parser.error(f"unrecognized arguments: {' '.join(stray or extra)}")
    if extra:
        args.overrides = list(args.overrides or []) + extra
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except (ConfigError, FileNotFoundError, ValueError) as exc:
        print(f"sampo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"sampo {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
