"""The wall-clock side of a run: elapsed time over invocations, the time budget of the schedule,
and the warning when a budget will end the run far short of its planned steps.

``TimeBudget`` counts the training loop's wall time (checkpoints and periodic evaluations
included), summed over resumed invocations. Under ``time_budget_minutes`` the learning-rate
schedule sits at ``max(update, steps * elapsed / budget)`` and the run completes when the
elapsed time reaches the budget. The elapsed time that counts is the main process's, shared with
the other ranks at every step (``shared``), so that every rank uses the same learning rate and
stops after the same step.

``ShortfallCheck`` estimates, once per invocation, how many updates the budget leaves room for
at the pace of ``PACE_STEPS`` steady steps (after the start-up step and any thread tuning), and
gives the one-line warning when that is below half the plan.
"""

from __future__ import annotations

import time
from collections.abc import Callable

SHORTFALL = 0.5  # warn when the budget leaves room for fewer than this share of the steps
PACE_STEPS = 10  # steady steps the projection measures


class TimeBudget:
    def __init__(self, steps: int, budget_minutes: float, wall_time: float = 0.0) -> None:
        self.steps = steps
        self.budget = 60.0 * budget_minutes  # seconds; 0 = none
        self.wall_time = wall_time  # seconds of earlier invocations (all of them once it ends)
        # Wall clock (seconds, monotonic); tests may replace it.
        self.clock: Callable[[], float] = time.monotonic
        self._loop_start: float | None = None
        self.shared = wall_time  # the main process's wall time at the last step's all-reduce

    @property
    def active(self) -> bool:
        return self.budget > 0

    def start(self) -> float:
        self._loop_start = self.clock()
        self.shared = self.wall_time
        return self._loop_start

    def stop(self) -> None:
        self.wall_time, self._loop_start = self.now(), None

    def left(self) -> float:
        """Seconds of the budget left (0 when spent or without one)."""
        return max(0.0, self.budget - self.now()) if self.active else 0.0

    def now(self) -> float:
        """Wall-clock seconds of the training loop so far, earlier invocations included."""
        if self._loop_start is None:
            return self.wall_time
        return self.wall_time + (self.clock() - self._loop_start)

    def position(self, update: int) -> float:
        """Position of the LR schedule for ``update``: the index, or ahead of it by the time
        budget, ``max(update, steps * elapsed / budget)``."""
        if not self.active:
            return update
        return max(float(update), self.steps * self.shared / self.budget)

    def progress(self, update: int) -> float:
        return min(1.0, self.position(update) / self.steps)

    def spent(self) -> bool:
        return self.active and self.shared >= self.budget

    def projection(self, done: int, since_step: int, since_time: float) -> int:
        """Updates the run will have made when the budget ends, at the pace of the updates after
        ``since_step`` (made from wall time ``since_time`` to now): ``done`` plus what the
        remaining time holds, at most ``steps``."""
        pace = (self.shared - since_time) / max(1, done - since_step)  # seconds per update
        left = max(0.0, self.budget - self.shared)
        return min(self.steps, done + int(left / max(pace, 1e-9)))


class ShortfallCheck:
    """Call ``observe(step)`` after every update; it returns ``(message, record)`` once, when the
    budget's projection falls short of ``SHORTFALL`` of the planned steps, else None.
    ``restart(step)`` measures the pace afresh from ``step`` (after the thread count changed)."""

    def __init__(self, budget: TimeBudget) -> None:
        self.budget = budget
        self._from: tuple[int, float] | None = None
        self.done = not budget.active

    def restart(self, step: int) -> None:
        self._from = (step, self.budget.shared)

    def observe(self, step: int) -> tuple[str, dict[str, float]] | None:
        if self.done:
            return None
        if self._from is None:
            self.restart(step)  # the pace is measured after the start-up step
            return None
        from_step, from_time = self._from
        if step - from_step < PACE_STEPS:
            return None
        self.done = True
        b = self.budget
        projected = b.projection(step, from_step, from_time)
        if projected >= SHORTFALL * b.steps:
            return None
        pace = (b.shared - from_time) / (step - from_step)
        message = (
            f"time budget {b.budget / 60:g} min at {pace:.3g} s/step leaves "
            f"room for about {projected} of the planned {b.steps} steps "
            f"({100 * projected / b.steps:.0f} %); the learning-rate schedule still completes, "
            "on fewer steps (a slower or busier machine than the preset assumes)"
        )
        record = {"planned_steps": b.steps, "projected_steps": projected, "s_per_step": pace}
        return message, record
