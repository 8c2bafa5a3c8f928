"""Options and checks that every ``sampo`` command shares."""

from __future__ import annotations

import argparse


def add_common(p: argparse.ArgumentParser, data: bool = True, out: bool = True) -> None:
    """The options every data command shares."""
    if data:
        p.add_argument("--data", metavar="DIR", help="episode store to read")
    if out:
        p.add_argument("--out", metavar="DIR", help="run or dataset directory to write")
    p.add_argument("--preset", metavar="NAME", help="shipped YAML preset (or path to a YAML file)")
    p.add_argument("overrides", nargs="*", metavar="key=value", help="config overrides")


def require(args: argparse.Namespace, *names: str) -> None:
    """Refuse a command run without the ``--data`` / ``--out`` directories it needs."""
    for name in names:
        if not getattr(args, name, None):
            raise ValueError(f"--{name} DIR is required")
