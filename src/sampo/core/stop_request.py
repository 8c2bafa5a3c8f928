"""SIGINT / SIGTERM outside a training loop (which has its own handlers, sampo.engine.signals).

A command's handler raises at once (``Terminated`` for SIGTERM, ``KeyboardInterrupt`` for SIGINT),
so the work unwinds like Ctrl-C: directory locks are released and atomic writes left whole. A
signal that lands inside a C callback (pymunk's debug drawing, through cffi, renders every
gym-pusht frame) has its exception printed and dropped by cffi, and the work would run on to its
end; so the handler also records the signal, and the loops that step the simulator call
:func:`raise_if_requested` after each step, where the request is honoured.
"""

from __future__ import annotations

import signal

_pending: list[int] = []


class Terminated(KeyboardInterrupt):
    """SIGTERM: unwinds like Ctrl-C (exit status 143 at the command line)."""


def _exception(signum: int) -> KeyboardInterrupt:
    return Terminated() if signum == signal.SIGTERM else KeyboardInterrupt()


def on_signal(signum, frame) -> None:
    """The handler: record the request, then raise."""
    _pending.append(signum)
    raise _exception(signum)


def raise_if_requested() -> None:
    """Raise the exception of a recorded SIGINT / SIGTERM that something swallowed."""
    if _pending:
        raise _exception(_pending[-1])


def clear() -> None:
    """Forget recorded requests (when a command has finished handling them)."""
    _pending.clear()
