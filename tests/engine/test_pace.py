"""The pace of a time-budgeted run: the CPU thread count that is actually faster, and the warning
when the budget leaves room for far fewer steps than planned (fake timers, no timed tests)."""

from __future__ import annotations

import pytest
import torch

from sampo.engine import LossFunction, Trainer
from sampo.engine.budget import ShortfallCheck, TimeBudget
from sampo.engine.logger import read_log
from sampo.engine.threads import ThreadTuner, auto_candidates
from tests.engine.train_toy import RegressionData, fast_config, make_model, mse_loss

CPU = torch.device("cpu")


def _decided_tuner(retune_seconds=100.0) -> ThreadTuner:
    tuner = ThreadTuner([2, 1], probe_steps=3, skip_steps=1, retune_seconds=retune_seconds)
    assert tuner.threads() == 2 and not tuner.record(5.0, now=5.0)  # start-up step: not timed
    # consecutive probes at each count; one slow outlier at 1 thread does not decide
    probes = [(2, 0.31), (2, 0.30), (2, 0.29), (1, 0.12), (1, 0.90), (1, 0.11)]
    results = []
    for i, (n, seconds) in enumerate(probes):
        assert tuner.measuring and tuner.threads() == n
        results.append(tuner.record(seconds, now=6.0 + i))
    assert results == [False] * 5 + [True]
    return tuner


def test_the_tuner_keeps_the_faster_count_and_measures_again_later():
    tuner = _decided_tuner()
    assert tuner.choice == 1 and tuner.medians == {2: pytest.approx(0.30), 1: pytest.approx(0.12)}
    assert tuner.threads() == 1 and "CPU threads: 1" in tuner.describe()
    # the chosen count stays until retune_seconds have passed, then the other one is measured
    # again (the chosen one's last step times count)
    for now in (60.0, 80.0):
        assert not tuner.record(0.1, now=now) and tuner.threads() == 1
    assert not tuner.record(0.1, now=112.0) and tuner.measuring and tuner.threads() == 2
    again = [tuner.record(0.05, now=113.0 + i) for i in range(3)]
    assert again == [False, False, True]  # three probes at 2 threads, none at 1
    assert tuner.choice == 2 and tuner.rounds == 2  # the machine got quieter
    assert tuner.medians == {2: pytest.approx(0.05), 1: pytest.approx(0.1)}


def test_a_clearly_slower_count_is_probed_once_in_a_later_round():
    tuner = _decided_tuner()
    for now in (60.0, 80.0, 112.0):
        tuner.record(0.1, now=now)
    assert tuner.threads() == 2
    assert tuner.record(0.5, now=113.0)  # > 2 x 0.1: decided after one step
    assert tuner.choice == 1 and tuner.rounds == 2 and tuner.medians[2] == 0.5


def test_a_tie_goes_to_fewer_threads():
    tuner = ThreadTuner([4, 2, 1], probe_steps=1, skip_steps=0)
    for d in (0.2, 0.2, 0.2):
        tuner.record(d, now=0.0)
    assert tuner.choice == 1


def test_the_engine_tunes_only_an_unfixed_budgeted_single_process_cpu_run(monkeypatch):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.setattr(torch, "get_num_threads", lambda: 4)
    assert auto_candidates(0, CPU, 1, budget=True) == [4, 2, 1]
    assert auto_candidates(2, CPU, 1, budget=True) == []  # fixed by train.num_threads
    assert auto_candidates(0, torch.device("cuda"), 1, budget=True) == []
    assert auto_candidates(0, CPU, 2, budget=True) == []  # several processes
    assert auto_candidates(0, CPU, 1, budget=False) == []  # exact runs keep torch's default
    monkeypatch.setenv("OMP_NUM_THREADS", "4")
    assert auto_candidates(0, CPU, 1, budget=True) == []  # fixed in the environment
    monkeypatch.delenv("OMP_NUM_THREADS")
    monkeypatch.setattr(torch, "get_num_threads", lambda: 1)
    assert auto_candidates(0, CPU, 1, budget=True) == []  # nothing to choose from


def test_the_projection_warns_once_below_half_the_plan():
    budget = TimeBudget(steps=1000, budget_minutes=1.0)  # 60 s
    check = ShortfallCheck(budget)
    budget.shared = 5.0  # the start-up step took 5 s
    assert check.observe(1) is None
    found = None
    for step in range(2, 12):
        budget.shared += 0.5  # then 0.5 s per step: 1 + 10 + (60 - 10) / 0.5 = 111 steps
        found = check.observe(step) or found
    message, record = found
    assert record == {"planned_steps": 1000, "projected_steps": 111, "s_per_step": 0.5}
    assert "111 of the planned 1000 steps (11 %)" in message and "\n" not in message
    assert check.observe(12) is None  # once
    fits = ShortfallCheck(TimeBudget(steps=100, budget_minutes=1.0))
    fits.budget.shared = 1.0
    results = [fits.observe(s) for s in range(1, 13)]
    assert all(r is None for r in results) and fits.done  # 0 s per step: room for all


def test_a_budgeted_run_trains_on_the_faster_count_and_says_it_is_short(
    tmp_path, monkeypatch, capsys
):
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    before = torch.get_num_threads()
    torch.set_num_threads(2)
    now = [0.0]
    used = []

    def loss_on_a_busy_machine(model, batch, state):
        used.append(torch.get_num_threads())
        now[0] += 3.0 if torch.get_num_threads() == 2 else 1.0  # 2 threads: 3x slower
        return mse_loss(model, batch, state)

    try:
        cfg = fast_config(steps=1000, time_budget_minutes=0.5, log_every=100)  # 30 s
        tr = Trainer(LossFunction(make_model(), loss_on_a_busy_machine), RegressionData(),
                     tmp_path, cfg)  # fmt: skip
        tr.clock = lambda: now[0]
        with pytest.warns(UserWarning, match="about 22 of the planned 1000 steps") as caught:
            result = tr.fit()
        assert torch.get_num_threads() == 2  # put back after the run
    finally:
        torch.set_num_threads(before)
    # start-up step and 3 probes at 2 threads, 3 probes at 1, then 1 thread to the end
    assert used[:7] == [2, 2, 2, 2, 1, 1, 1] and set(used[7:]) == {1}
    threads = read_log(tmp_path, kind="threads")
    assert threads[0]["threads"] == 1 and threads[0]["step_s_2"] == 3.0
    assert threads[0]["step_s_1"] == 1.0
    assert result.status == "completed" and result.time_budget_bound
    assert result.step == 22  # 4 x 3 s + 3 x 1 s + 15 x 1 s = 30 s
    (budget,) = read_log(tmp_path, kind="budget")
    assert (budget["planned_steps"], budget["projected_steps"]) == (1000, 22)
    assert "CPU threads: 1" in capsys.readouterr().err
    # a warning (the CLI prints "sampo CMD: warning: ..."), not a second "[sampo] warning" prefix
    assert str(caught[0].message).startswith("time budget 0.5 min")


def test_the_budget_left_counts_earlier_invocations_and_stops_at_zero():
    """What the progress bar shows beside its step-count ETA under a time budget."""
    assert TimeBudget(steps=10, budget_minutes=0.0).left() == 0.0  # no budget
    budget = TimeBudget(steps=10, budget_minutes=1.0, wall_time=20.0)  # 20 s spent before
    now = [100.0]
    budget.clock = lambda: now[0]
    budget.start()
    now[0] += 15.0
    assert budget.left() == 25.0
    now[0] += 60.0
    assert budget.left() == 0.0
