"""The ranking by horizon (ours): policies ranked by their coverage after k steps of the same
episodes, an ended episode holding its last value, the final horizon equal to the final-coverage
ranking, and no figures from parts cached without traces."""

from __future__ import annotations

import math

import pytest

from sampo.evaluation.ranking_horizon import by_horizon, coverage_at, horizons_for
from sampo.evaluation.ranking_report import horizon_markdown as markdown
from sampo.metrics.ranking import ranking_agreement


def _episode(real, imagined):
    return {"real": {"coverage": real, "initial_coverage": 0.0, "final_coverage": real[-1]},
            "imagined": {"coverage": imagined, "final_coverage": imagined[-1]}}  # fmt: skip


def test_coverage_at_holds_the_last_value_after_an_early_end():
    trace = [0.1, 0.5, 0.96]  # success after 3 steps
    assert coverage_at(trace, 0.0, 1) == 0.1
    assert coverage_at(trace, 0.0, 3) == 0.96
    assert coverage_at(trace, 0.0, 50) == 0.96
    assert coverage_at([], 0.3, 10) == 0.3
    with pytest.raises(ValueError, match="k must be"):
        coverage_at(trace, 0.0, 0)


def test_horizons_stop_at_the_run_length_and_include_it():
    assert horizons_for(100) == [5, 10, 25, 50, 75, 100]
    assert horizons_for(30) == [5, 10, 25, 30]
    assert horizons_for(3) == [3]


def test_a_simulator_right_early_and_inverted_late():
    # three policies over 10 steps: the imagined ranking agrees at k = 5 and is inverted at 10
    steps = 10
    real = {"a": [0.1] * 5 + [0.9] * 5, "b": [0.05] * 5 + [0.5] * 5, "c": [0.0] * 10}
    imag = {"a": [0.2] * 5 + [0.0] * 5, "b": [0.1] * 5 + [0.3] * 5, "c": [0.0] * 5 + [0.6] * 5}
    recs = {n: {"episodes": [_episode(real[n], imag[n])] * 2} for n in real}
    rows = by_horizon(recs, steps)
    assert [r["steps"] for r in rows] == [5, 10]
    assert rows[0]["spearman"] == pytest.approx(1.0) and rows[0]["kendall"] == pytest.approx(1.0)
    assert rows[1]["spearman"] == pytest.approx(-1.0)
    final = ranking_agreement(list(real), [v[-1] for v in real.values()],
                              [v[-1] for v in imag.values()])  # fmt: skip
    for key in ("spearman", "kendall", "mean_abs_delta", "max_abs_delta"):
        assert rows[-1][key] == pytest.approx(final[key])
    assert rows[0]["mean_abs_delta"] == pytest.approx(100 * (0.1 + 0.05 + 0.0) / 3)
    assert rows[0]["real"] == {"a": 0.1, "b": 0.05, "c": 0.0}
    text = "\n".join(markdown(rows))
    assert "| 5 | 1.000 (1.00 to 1.00) | 1.000 |" in text and "| 10 | -1.000 (" in text


def test_tied_real_scores_give_an_undefined_rank_and_old_parts_none():
    recs = {n: {"episodes": [_episode([0.0, 0.0], [0.0, v])]} for n, v in (("a", 0.1), ("b", 0.2))}
    rows = by_horizon(recs, 2)
    assert math.isnan(rows[-1]["spearman"])  # both real coverages 0: a constant list
    assert "n/a" in "\n".join(markdown(rows))
    del recs["a"]["episodes"][0]["imagined"]["coverage"]
    assert by_horizon(recs, 2) is None
    assert "no coverage traces" in "\n".join(markdown(None))
