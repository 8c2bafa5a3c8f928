"""The pace of a run, after each step (``Trainer.fit``): the CPU thread count of the next step
(``threads.ThreadTuner``, logged as ``threads`` when it decides) and, once per invocation, the
projection of the time budget (``budget.ShortfallCheck``), warned about and logged as
``budget`` when the budget leaves room for far fewer steps than planned.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING

import torch

if TYPE_CHECKING:
    from sampo.engine.trainer import Trainer


def after_step(tr: Trainer, record: dict[str, float]) -> None:
    """The thread count of the next step, and (once) the projection of the time budget."""
    if tr.tuner is not None:
        if tr.tuner.record(record["step_time"], tr.budget.now()):
            tr._say(tr.tuner.describe())
            timings = {f"step_s_{c}": m for c, m in tr.tuner.medians.items()}
            tr.logger.log(tr.step, {"threads": tr.tuner.choice, **timings}, "threads")
            tr.shortfall.restart(tr.step)
        if tr.tuner.threads() != torch.get_num_threads():
            torch.set_num_threads(tr.tuner.threads())
        if tr.tuner.rounds == 0:
            return  # the pace is measured at the chosen count
    found = tr.shortfall.observe(tr.step)
    if found is not None:
        if tr.is_main:  # the CLI prints it as "sampo CMD: warning: ..."
            warnings.warn(found[0], stacklevel=2)
        tr.logger.log(tr.step, found[1], kind="budget")
