"""The study's statistics against explicit reference computations."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from worker.study import stats


def exact_bootstrap_percentile(groups, stat, level=0.95):
    """Every resample of every group enumerated (n^n each): the exact bootstrap distribution."""
    per_group = [list(itertools.product(g, repeat=len(g))) for g in groups]
    values = np.sort([stat(*combo) for combo in itertools.product(*per_group)])
    a = (1 - level) / 2
    return np.quantile(values, a), np.quantile(values, 1 - a)


def test_mean_ci_equals_the_exact_bootstrap() -> None:
    x = [0.20, 0.35, 0.50, 0.55, 0.90]
    iv = stats.mean_ci(x)
    assert iv.estimate == pytest.approx(np.mean(x), abs=1e-12)
    lo, hi = exact_bootstrap_percentile([x], lambda s: np.mean(s))
    # 9,999 Monte Carlo resamples against the 3,125 exact ones.
    assert iv.low == pytest.approx(lo, abs=0.02)
    assert iv.high == pytest.approx(hi, abs=0.02)
    assert stats.mean_cis([x])[0] == iv


def test_difference_and_ratio_ci_equal_the_exact_two_sample_bootstrap() -> None:
    a, b = [0.6, 0.7, 0.9, 1.0], [0.3, 0.5, 0.6, 0.65]
    d = stats.compare_ci(a, b)
    assert d.estimate == pytest.approx(np.mean(a) - np.mean(b), abs=1e-12)
    lo, hi = exact_bootstrap_percentile([a, b], lambda x, y: np.mean(x) - np.mean(y))
    assert (d.low, d.high) == (pytest.approx(lo, abs=0.02), pytest.approx(hi, abs=0.02))
    r = stats.compare_ci(a, b, ratio=True)
    assert r.estimate == pytest.approx(np.mean(a) / np.mean(b))
    lo, hi = exact_bootstrap_percentile([a, b], lambda x, y: np.mean(x) / np.mean(y))
    assert (r.low, r.high) == (pytest.approx(lo, abs=0.05), pytest.approx(hi, abs=0.05))


def test_one_seed_gives_no_interval() -> None:
    assert stats.mean_ci([0.4]) == stats.Interval(0.4, None, None, (1,))
    assert stats.compare_ci([0.4, 0.5], [0.1]).low is None


def test_auc_steps_final_by_hand() -> None:
    x = np.array([500.0, 1000, 1500, 2000, 2500])
    y = np.array([0.0, 0.2, 0.6, 1.0, 1.0])
    # trapezoids: (0+.2)/2 + (.2+.6)/2 + (.6+1)/2 + (1+1)/2 = 2.3 intervals of 500 over 2000
    assert stats.auc(x, y) == pytest.approx(2.3 * 500 / 2000)
    assert stats.auc(x, y, upto=1000) == pytest.approx(0.1)  # first quarter of 4,000 steps
    assert stats.steps_to_threshold(x, y, 0.9, 2500) == 2000
    assert stats.steps_to_threshold(x, y * 0.5, 0.9, 2500) == 2500  # censored at the budget
    assert stats.final(x, y, 2500) == 1.0
    assert list(stats.moving_average(np.array([1.0, 3, 5, 7]), 2)) == [1, 2, 4, 6]


def test_goal_percentile_and_obstacle_ratio_by_hand() -> None:
    values = np.arange(16, dtype=float).reshape(4, 4)  # rows along y, cols along x
    grid = {"values": values, "extent": [0.0, 3.0, 0.0, 3.0], "goal": [3.0, 3.0]}
    assert stats.chosen_goal_percentile(grid) == pytest.approx(15.5 / 16)  # the top cell
    assert stats.bilinear(values, grid["extent"], 1.5, 0.5) == pytest.approx(3.5)
    assert stats.chosen_goal_percentile({**grid, "goal": [1.5, 0.5]}) == pytest.approx(4 / 16)
    # obstacle at the cell (x=0, y=0); radius 1.0 takes (0,0), (1,0), (0,1)
    ob = {"values": values, "extent": [0.0, 3.0, 0.0, 3.0], "obstacle": [0.0, 0.0, 0.0, 0.0]}
    near = np.mean([0, 1, 4])
    far = (values.sum() - 5) / 13
    assert stats.obstacle_sigma_ratio(ob, radius=1.0) == pytest.approx(near / far)


@pytest.mark.parametrize(
    ("low", "high", "expect", "verdict"),
    [
        (0.01, 0.2, "above", "holds"),
        (-0.01, 0.2, "above", "inconclusive"),  # overlaps 0: never holds
        (0.0, 0.2, "above", "inconclusive"),  # touches 0
        (-0.3, -0.01, "above", "contradicted"),
        (-0.02, 0.04, "not_above", "holds"),  # an advantage over the 0.05 margin is excluded
        (-0.02, 0.08, "not_above", "inconclusive"),
        (0.01, 0.03, "not_above", "contradicted"),
    ],
)
def test_verdict_rules(low: float, high: float, expect: str, verdict: str) -> None:
    iv = stats.Interval(0.1, low, high, (5, 5))
    assert stats.pair_verdict(iv, expect, 0.0, 0.0, margin=0.05) == verdict


def test_ratio_claim_with_separate_contradiction_bound() -> None:
    iv = stats.Interval(1.5, 1.2, 1.8, (5, 5))  # between 1 and 2
    assert stats.pair_verdict(iv, "above", 2.0, 1.0) == "inconclusive"
    assert stats.pair_verdict(stats.Interval(0.8, 0.7, 0.9, (5, 5)), "above", 2.0, 1.0) == (
        "contradicted"
    )


def test_combine() -> None:
    assert stats.combine(["holds", "holds"]) == "holds"
    assert stats.combine(["holds", "inconclusive"]) == "inconclusive"
    assert stats.combine(["holds", "contradicted"]) == "contradicted"
    assert stats.combine([]) == "inconclusive"
