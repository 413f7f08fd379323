"""Uncertainty-based sampling rules (paper IV-A)."""

import numpy as np
import pytest

from worker.core.goal_selection import score_summary, select_goal


def test_argmax_picks_highest_variance_candidate() -> None:
    rng = np.random.default_rng(0)
    for _ in range(50):
        scores = rng.random(1000)
        assert select_goal(scores, "argmax", rng) == int(np.argmax(scores))


@pytest.mark.slow
def test_proportional_samples_with_sigma_frequencies() -> None:
    rng = np.random.default_rng(1)
    scores = np.array([0.0, 1.0, 2.0, 7.0])
    n = 40_000
    counts = np.bincount([select_goal(scores, "proportional", rng) for _ in range(n)], minlength=4)
    expected = scores / scores.sum()
    # 5 standard errors of a binomial proportion: fails for a wrong rule, not by chance.
    se = np.sqrt(expected * (1 - expected) / n)
    assert counts[0] == 0
    assert np.all(np.abs(counts / n - expected) <= 5 * se + 1e-12)


def test_proportional_with_all_zero_scores_is_uniform() -> None:
    rng = np.random.default_rng(2)
    picks = [select_goal(np.zeros(5), "proportional", rng) for _ in range(5000)]
    assert set(picks) == set(range(5))


def test_uniform_ignores_scores() -> None:
    rng = np.random.default_rng(3)
    scores = np.array([0.0, 0.0, 100.0])
    counts = np.bincount([select_goal(scores, "uniform", rng) for _ in range(30_000)], minlength=3)
    assert np.all(np.abs(counts / 30_000 - 1 / 3) < 0.02)


def test_unknown_rule_is_an_error() -> None:
    with pytest.raises(ValueError, match="goal_selection"):
        select_goal(np.ones(3), "greedy", np.random.default_rng())  # type: ignore[arg-type]


def test_score_summary() -> None:
    s = score_summary(np.array([1.0, 3.0, 2.0]), 1)
    assert s == {
        "score_mean": 2.0,
        "score_std": pytest.approx(np.std([1, 3, 2])),
        "score_min": 1.0,
        "score_max": 3.0,
        "score_chosen": 3.0,
    }
