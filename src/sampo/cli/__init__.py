"""The ``sampo`` command line: a thin layer over the packages; every command is a Python function.

Each command group is a module of this package with ``register(subparsers)``; this file only
gathers them (``COMMAND_MODULES``), and ``common`` holds the shared options. Conventions shared by
all commands: ``--data DIR`` (an episode store), ``--out DIR`` (a run or dataset directory),
``--preset NAME`` (a shipped YAML preset), then ``key=value`` overrides.

Errors: bad input (a corrupt file, a wrong key, a directory in use) is one line
``sampo CMD: error: ...`` naming the file or key, exit code 2; any other exception is one line
too, exit code 1. ``--debug`` (anywhere on the line) shows the traceback instead, and warnings in
Python's own format; without it a warning is one line ``sampo CMD: warning: ...``.
"""

from __future__ import annotations

import argparse
import importlib
import signal
import sys
import threading
import traceback
import warnings

from sampo import __version__
from sampo.cli.common import join_ode_steps, stopped_by_sigterm
from sampo.core import stop_request
from sampo.core.config import ConfigError
from sampo.core.lock import DirectoryLockedError

# Errors of the input or the environment: one line, exit code 2.
USER_ERRORS = (ConfigError, ValueError, OSError, DirectoryLockedError)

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
    "rollout",
    "play",
    "control",
]


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="sampo",
        description="SAMPO++ action-controlled world models: data, training, evaluation, control.",
    )
    parser.add_argument("--version", action="version", version=f"sampo {__version__}")
    parser.add_argument(
        "--debug",
        action="store_true",
        help="show the traceback of an error (the option may stand anywhere on the line)",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(f"sampo.cli.{name}").register(sub)
    return parser


def _one_line(exc: BaseException) -> str:
    lines = [x.strip() for x in str(exc).strip().splitlines() if x.strip()]
    return lines[0] if lines else type(exc).__name__


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    argv = join_ode_steps([a for a in argv if a != "--debug"])
    parser = build_parser()
    # key=value overrides may stand anywhere after the command, also after options
    args, extra = parser.parse_known_args(argv)
    stray = [x for x in extra if x.startswith("-") or "=" not in x]
    # config overrides, or the model.KEY=VALUE inference options of the commands that load a model
    target = next((k for k in ("overrides", "inference") if hasattr(args, k)), None)
    if stray or (extra and target is None):  # named by the command's own parser
        commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
        own = commands.choices.get(getattr(args, "command", None), parser)
        own.error(f"unrecognized arguments: {' '.join(stray or extra)}")
    if extra:
        setattr(args, target, list(getattr(args, target) or []) + extra)
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    if debug:  # the traceback, with the exit status of the same error without --debug
        try:
            return _run(args)
        except USER_ERRORS:
            traceback.print_exc()
            return 2
    name = f"sampo {args.command}"

    def show(message, category, filename, lineno, file=None, line=None) -> None:
        from tqdm import tqdm  # above an active progress bar, not through it

        tqdm.write(f"{name}: warning: {_one_line(message)}", file=sys.stderr)

    with warnings.catch_warnings():
        warnings.showwarning = show
        try:
            return _run(args)
        except USER_ERRORS as exc:
            print(f"{name}: error: {_one_line(exc)}", file=sys.stderr)
            return 2
        except Exception as exc:  # a bug: still one line, the traceback with --debug
            print(
                f"{name}: error: {type(exc).__name__}: {_one_line(exc)} "
                "(unexpected; rerun with --debug for the traceback)",
                file=sys.stderr,
            )
            return 1


def _quiet_interrupts(unraisable) -> None:
    """A Ctrl-C / SIGTERM that a C callback dropped (cffi prints it as 'Exception ignored'): no
    traceback, the request is honoured after the simulator step (sampo.core.stop_request)."""
    if not isinstance(unraisable.exc_value, KeyboardInterrupt):
        sys.__unraisablehook__(unraisable)


def _run(args: argparse.Namespace) -> int:
    old = {}
    hook = sys.unraisablehook
    sys.unraisablehook = _quiet_interrupts
    if threading.current_thread() is threading.main_thread():
        old = {s: signal.signal(s, stop_request.on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt as exc:
        term = isinstance(exc, stop_request.Terminated)
        term = term or stopped_by_sigterm(getattr(exc, "result", None))
        why = "terminated (SIGTERM)" if term else "interrupted"
        print(f"sampo {args.command}: {why}; rerun the same command to resume", file=sys.stderr)
        return 143 if term else 130
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        stop_request.clear()
        sys.unraisablehook = hook


if __name__ == "__main__":
    sys.exit(main())
