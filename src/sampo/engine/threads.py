"""The number of CPU threads that actually trains faster, measured on the run's own steps.

On a CPU shared with other busy processes, more intra-op threads can be much slower: each
parallel region waits at its barrier for a thread that the scheduler has preempted (measured on
a 2-core machine beside one other CPU-bound process: 60 tokenizer steps took 103.6 s on two
threads and 49.1 s on one). A time-budgeted run on such a machine silently trains on fewer
steps, so the engine measures instead of guessing: ``ThreadTuner`` runs a few consecutive steps
at each candidate count (the median of ``probe_steps`` step times each, the run's first step
excluded as start-up), keeps the fastest, and measures again every ``retune_seconds`` of wall
time, since the load of a shared machine changes. The steps it times are ordinary training
steps; only their thread count differs. To keep the cost of measuring small, a later round
reuses the last step times at the chosen count, and a candidate whose first step takes more
than ``CLEARLY_SLOWER`` times the best median so far is not run again in that round (measured
here beside other busy processes: 5.1 s per tokenizer step on two threads, 1.4 s on one).

``auto_candidates`` says when the engine tunes: on a CPU, in a single process, under a time
budget (the one case where speed decides the result, and which is not reproducible step by step
anyway), unless the thread count is fixed (``train.num_threads > 0`` or ``OMP_NUM_THREADS``).
"""

from __future__ import annotations

import os
import statistics

import torch

CLEARLY_SLOWER = 2.0


def auto_candidates(num_threads: int, device: torch.device, world_size: int, budget: bool) -> list:
    """The thread counts to try, largest first (the current count among them), or [] when the
    engine does not tune (see the module docstring)."""
    if num_threads > 0 or device.type != "cpu" or world_size > 1 or not budget:
        return []
    if os.environ.get("OMP_NUM_THREADS"):
        return []
    n = torch.get_num_threads()
    counts = []
    while n >= 1:
        counts.append(n)
        n //= 2
    return counts if len(counts) > 1 else []


class ThreadTuner:
    """Decides the thread count of each step from the durations of the steps before it.

    Call ``threads()`` before a step (the count it should run with) and ``record(seconds, now)``
    after it. ``choice`` is the decided count (None while measuring); ``medians`` the measured
    seconds per step of each candidate in the last round.
    """

    def __init__(
        self,
        candidates: list[int],
        probe_steps: int = 3,
        skip_steps: int = 1,
        retune_seconds: float = 300.0,
    ) -> None:
        if not candidates or probe_steps < 1:
            raise ValueError("ThreadTuner: needs candidates and probe_steps >= 1")
        self.candidates = list(candidates)
        self.probe_steps, self.retune_seconds = probe_steps, retune_seconds
        self._skip = skip_steps
        self.choice: int | None = None
        self.medians: dict[int, float] = {}
        self.rounds = 0  # completed measuring rounds
        self._times: dict[int, list[float]] = {}
        self._recent: list[float] = []  # the last step times at the chosen count
        self._decided_at = 0.0

    @property
    def measuring(self) -> bool:
        return self.choice is None

    def threads(self) -> int:
        """The thread count for the next step."""
        if self.choice is not None:
            return self.choice
        for n in self.candidates:
            if len(self._times.get(n, [])) < self.probe_steps:
                return n
        return self.candidates[0]  # unreachable: a full round decides

    def record(self, seconds: float, now: float) -> bool:
        """Account for a step that took ``seconds``, ending at wall time ``now``. Returns True
        when this step completed a measuring round (a decision was made)."""
        if self._skip > 0:
            self._skip -= 1
            return False
        if self.choice is not None:
            self._recent = [*self._recent, seconds][-self.probe_steps :]
            if now - self._decided_at >= self.retune_seconds:  # measure again from the next step
                kept = self._recent if len(self._recent) == self.probe_steps else []
                self.choice, self._times = None, {self.choice: kept} if kept else {}
            return False
        n = self.threads()
        times = self._times.setdefault(n, [])
        times.append(seconds)
        done = [c for c in self.candidates if len(self._times.get(c, [])) >= self.probe_steps]
        best = min((statistics.median(self._times[c]) for c in done if c != n), default=None)
        if best is not None and len(times) == 1 and seconds > CLEARLY_SLOWER * best:
            times.extend([seconds] * (self.probe_steps - 1))  # clearly slower: no more probes
        if any(len(self._times.get(c, [])) < self.probe_steps for c in self.candidates):
            return False
        self.medians = {c: statistics.median(self._times[c]) for c in self.candidates}
        self.choice = min(self.candidates, key=lambda c: (self.medians[c], c))
        self._decided_at = now
        self._recent = list(self._times[self.choice])
        self.rounds += 1
        return True

    def describe(self) -> str:
        """One line: the decided count and the measurements behind it."""
        timings = ", ".join(f"{c}: {self.medians[c]:.3g} s" for c in self.candidates)
        return f"[sampo] CPU threads: {self.choice} (median step time per thread count {timings})"
