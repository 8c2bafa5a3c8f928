"""Ranking agreement between real and imagined policy scores: Spearman's rho and Kendall's tau-b
on known inputs (with ties), the per-policy |delta| and its mean and max."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sampo.metrics.ranking import average_ranks, kendall, ranking_agreement, spearman


def test_spearman_and_kendall_on_known_inputs():
    x, y = [1, 2, 3, 4, 5], [2, 1, 4, 3, 5]  # two adjacent swaps
    assert spearman(x, y) == pytest.approx(1 - 6 * 4 / (5 * 24))  # 0.8
    assert kendall(x, y) == pytest.approx((8 - 2) / 10)  # 0.6
    assert spearman(x, x[::-1]) == pytest.approx(-1.0) and kendall(x, x[::-1]) == -1.0
    # monotone but not linear: both are 1
    assert spearman([0.01, 0.1, 0.5, 0.9], [0.0, 0.02, 0.03, 0.6]) == pytest.approx(1.0)


def test_ties_use_average_ranks_and_tau_b():
    assert list(average_ranks([3.0, 1.0, 3.0, 2.0])) == [3.5, 1.0, 3.5, 2.0]
    x, y = [1, 2, 2, 3], [1, 2, 3, 4]
    assert spearman(x, y) == pytest.approx(4.5 / math.sqrt(4.5 * 5))  # 0.94868
    assert kendall(x, y) == pytest.approx(5 / math.sqrt(5 * 6))  # 0.91287
    assert math.isnan(spearman([1, 1, 1], [1, 2, 3])) and math.isnan(kendall([1, 1], [0, 2]))


def test_agreement_deltas_and_bad_inputs():
    a = ranking_agreement(["a", "b", "c"], [0.5, 0.2, 0.0], [0.4, 0.35, 0.0])
    assert a["abs_delta"] == pytest.approx({"a": 10.0, "b": 15.0, "c": 0.0})
    assert a["mean_abs_delta"] == pytest.approx(25 / 3) and a["max_abs_delta"] == pytest.approx(15)
    assert a["spearman"] == pytest.approx(1.0)
    with pytest.raises(ValueError, match="one length"):
        spearman([1, 2], [1, 2, 3])
    with pytest.raises(ValueError, match="NaN"):
        kendall([1, float("nan")], [1, 2])
    with pytest.raises(ValueError, match="at least 2"):
        spearman([1], [1])
    with pytest.raises(ValueError, match="names"):
        ranking_agreement(["a"], [1, 2], [1, 2])


def test_spearman_interval_is_tight_when_episodes_agree_and_wide_when_they_do_not():
    from sampo.metrics.ranking import spearman_interval

    rng = np.random.default_rng(0)
    real = np.array([[0.1], [0.3], [0.5], [0.7]]) + rng.normal(0, 0.01, (4, 10))
    # a simulator that reproduces every episode (up to small noise): rho 1 in every draw
    same = spearman_interval(real, real + rng.normal(0, 0.001, (4, 10)), draws=300)
    assert same["low"] == pytest.approx(1.0) and same["high"] == pytest.approx(1.0)
    # imagined scores unrelated to the policies (pure noise): a wide interval
    noise = spearman_interval(real, rng.uniform(0, 1, (4, 10)), draws=300)
    assert noise["high"] - noise["low"] >= 0.8 and noise["undefined"] == 0
    # every real score tied: rho undefined in every draw
    tied = spearman_interval(np.zeros((3, 5)), rng.uniform(0, 1, (3, 5)), draws=50)
    assert tied["undefined"] == 50 and math.isnan(tied["low"])
    with pytest.raises(ValueError, match="policies >= 2"):
        spearman_interval(np.zeros((1, 5)), np.zeros((1, 5)))
