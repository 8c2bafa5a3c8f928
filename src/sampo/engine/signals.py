"""SIGINT / SIGTERM during a run: finish the current step, write a checkpoint, return.

``StopSignals(trainer)`` installs the handlers (main thread only) for the duration of a run and
``restore()`` puts the previous ones back. The first signal sets the trainer's ``stop_reason``
(with several ranks, every rank stops after the same step: the flag travels in the step's
reduction); a second one aborts at once, without a checkpoint.
"""

from __future__ import annotations

import signal
import sys
import threading
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sampo.engine.trainer import Trainer

SIGNALS = (signal.SIGINT, signal.SIGTERM)


class StopSignals:
    def __init__(self, trainer: Trainer) -> None:
        self.trainer = trainer
        self._old: dict[int, Any] = {}
        if threading.current_thread() is threading.main_thread():
            self._old = {s: signal.signal(s, self._on_signal) for s in SIGNALS}

    def _on_signal(self, signum: int, frame: Any) -> None:
        tr = self.trainer
        name = signal.Signals(signum).name
        if tr.stop_reason is not None:
            raise KeyboardInterrupt(f"second {name}: aborting without a checkpoint")
        tr.stop_reason = name
        if tr.is_main:
            print(
                f"\n[sampo] {name}: finishing step {tr.step + 1}, then writing a checkpoint "
                "(send it again to abort at once)",
                file=sys.stderr,
                flush=True,
            )

    def restore(self) -> None:
        for s, handler in self._old.items():
            signal.signal(s, handler)
        self._old = {}
