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
    assert stats.mean_t_bands([x])[0].estimate == iv.estimate


@pytest.mark.slow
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


# --------------------------------------------------------------------------- registered tests

D = [0.12, -0.03, 0.25, 0.08, 0.17, 0.02]


def test_t_interval_and_pvalues_equal_scipy() -> None:
    from scipy import stats as ss

    lo, hi = stats.t_interval(D)
    ref = ss.ttest_1samp(D, 0.0).confidence_interval(0.95)
    assert (lo, hi) == (pytest.approx(ref.low, abs=1e-12), pytest.approx(ref.high, abs=1e-12))
    # By hand: mean +- t_{0.975, 5} sd / sqrt(6), t_{0.975, 5} = 2.570581836.
    half = 2.570581836 * np.std(D, ddof=1) / np.sqrt(6)
    assert lo == pytest.approx(np.mean(D) - half, abs=1e-8)
    greater, less = stats.t_pvalues(D, 0.05)
    assert greater == pytest.approx(ss.ttest_1samp(D, 0.05, alternative="greater").pvalue)
    assert less == pytest.approx(ss.ttest_1samp(D, 0.05, alternative="less").pvalue)
    a, b = np.array([0.9, 0.8, 0.95, 0.7, 0.85]), np.array([0.7, 0.75, 0.8, 0.72, 0.6])
    paired = ss.ttest_rel(a, b, alternative="greater").pvalue
    assert stats.t_pvalues(a - b)[0] == pytest.approx(paired)


def test_t_pvalues_without_spread() -> None:
    assert stats.t_pvalues([500.0] * 5) == (0.0, 1.0)
    assert stats.t_pvalues([-1.0] * 3) == (1.0, 0.0)
    assert stats.t_pvalues([2.0, 2.0], 2.0) == (1.0, 1.0)


def test_sign_flip_is_exact_by_hand_and_equals_scipy() -> None:
    from scipy import stats as ss

    # Hand-computed: d = (1, 2, 3), mean 2. Of the 8 sign patterns the means are
    # (+-1 +-2 +-3)/3 = 2, 4/3, 2/3, 0, 0, -2/3, -4/3, -2: one is >= 2, one is <= -2.
    assert stats.sign_flip_pvalues([1.0, 2.0, 3.0]) == (1 / 8, 1.0)
    assert stats.sign_flip_pvalues([-1.0, -2.0, -3.0]) == (1.0, 1 / 8)
    # d = (1, -2, 3), mean 2/3: means >= 2/3 are 2, 4/3, 2/3 -> 3/8; <= 2/3: 6/8.
    assert stats.sign_flip_pvalues([1.0, -2.0, 3.0]) == (3 / 8, 6 / 8)
    # Against a reference: d - 1.
    assert stats.sign_flip_pvalues([2.0, 3.0, 4.0], 1.0) == (1 / 8, 1.0)
    # scipy's permutation test of paired samples flips the signs of the differences too.
    a = np.array([0.9, 0.8, 0.95, 0.7, 0.85, 0.6, 0.99])
    b = np.array([0.7, 0.75, 0.8, 0.72, 0.6, 0.65, 0.9])
    for alternative, k in (("greater", 0), ("less", 1)):
        ref = ss.permutation_test(
            (a, b),
            lambda x, y: np.mean(x - y),
            permutation_type="samples",
            alternative=alternative,
            n_resamples=np.inf,
        )
        assert stats.sign_flip_pvalues(a - b)[k] == pytest.approx(ref.pvalue, abs=1e-12)
    # The smallest p is 2^-n: n = 5 all positive.
    assert stats.sign_flip_pvalues([0.1, 0.2, 0.3, 0.4, 0.5])[0] == 1 / 32


def test_two_sample_tests_equal_scipy() -> None:
    from scipy import stats as ss

    a, b = [0.6, 0.7, 0.9, 1.0], [0.3, 0.5, 0.6, 0.65, 0.2]
    est, lo, hi = stats.welch_interval(a, b)
    assert est == pytest.approx(np.mean(a) - np.mean(b))
    ref = ss.ttest_ind(a, b, equal_var=False)
    ci = ref.confidence_interval(0.95)
    assert (lo, hi) == (pytest.approx(ci.low), pytest.approx(ci.high))
    assert stats.welch_pvalues(a, b)[0] == pytest.approx(
        ss.ttest_ind(a, b, equal_var=False, alternative="greater").pvalue
    )
    perm = ss.permutation_test(
        (a, b),
        lambda x, y: np.mean(x) - np.mean(y),
        permutation_type="independent",
        alternative="greater",
        n_resamples=np.inf,
    )
    assert stats.two_sample_permutation_pvalues(a, b)[0] == pytest.approx(perm.pvalue)


def test_holm_by_hand() -> None:
    # p sorted: 0.01 (x4 = 0.04), 0.02 (x3 = 0.06), 0.03 (x2 = 0.06), 0.5 (x1 = 0.5).
    assert stats.holm([0.03, 0.5, 0.01, 0.02]) == pytest.approx([0.06, 0.5, 0.04, 0.06])
    # Monotone: a later step never lowers the adjusted p; capped at 1.
    assert stats.holm([0.04, 0.001, 0.9]) == pytest.approx([0.08, 0.003, 0.9])
    assert stats.holm([0.6, 0.7]) == pytest.approx([1.0, 1.0])
    assert stats.holm([]) == []


def test_mean_test_sides() -> None:
    d = [0.1, 0.2, 0.15, 0.3, 0.25]
    up = stats.mean_test(d, 0.0, 0.0)
    assert up.p_perm_hold == 1 / 32 and up.p_perm_contra == 1.0
    assert up.p_t_hold == pytest.approx(stats.t_pvalues(d)[0])
    # not_above with margin 0.5: H1 d < 0.5 holds; contradiction is d > 0.
    down = stats.mean_test(d, 0.5, 0.0, hold_above=False)
    assert down.p_perm_hold == 1 / 32 and down.p_perm_contra == 1 / 32
    assert stats.mean_test([0.3], 0.0, 0.0).low is None


def test_steps_to_threshold_reads_a_trailing_mean() -> None:
    x = np.array([500.0, 1000, 1500, 2000, 2500])
    y = np.array([0.0, 0.6, 0.2, 0.7, 0.8])
    assert stats.steps_to_threshold(x, y, 0.5, 3000) == 1000
    # Trailing means of 2: 0, 0.3, 0.4, 0.45, 0.75.
    assert stats.steps_to_threshold(x, y, 0.5, 3000, window=2) == 2500
    assert stats.steps_to_threshold(x, y, 0.9, 3000) == 3000  # censored at the budget


def _coverage(draw, n: int, trials: int, interval) -> float:
    rng = np.random.default_rng(12345)
    hits = 0
    for _ in range(trials):
        sample, true_mean = draw(rng, n)
        lo, hi = interval(sample)
        hits += lo <= true_mean <= hi
    return hits / trials


@pytest.mark.slow
def test_the_registered_interval_covers_at_n5_and_the_bootstrap_does_not() -> None:
    """The paired t-interval at n = 5 covers the true mean difference >= 90% of the time
    (nominal 95%) for normal and for skewed differences; the percentile bootstrap, the old
    primary interval, under-covers on the same draws."""

    def normal(rng, n):
        return rng.normal(0.03, 0.05, n), 0.03

    def skewed(rng, n):  # gamma(shape 2): skewness 1.4, mean 2 * 0.02
        return rng.gamma(2.0, 0.02, n), 0.04

    def boot(sample):
        iv = stats.mean_ci(sample.tolist(), resamples=999)
        return iv.low, iv.high

    for draw in (normal, skewed):
        t_cov = _coverage(draw, 5, 2000, stats.t_interval)
        assert t_cov >= 0.90, f"{draw.__name__}: t-interval coverage {t_cov:.3f} < 0.90"
    b_cov = _coverage(normal, 5, 300, boot)
    assert b_cov < 0.90, f"bootstrap coverage {b_cov:.3f}: no longer under-covers at n = 5"


def test_a_trailing_mean_that_equals_the_level_reaches_it() -> None:
    """Against exact fractions: success rates are tenths, and their float moving average
    (a running sum) lands just under a level it equals after a long run."""
    from fractions import Fraction

    rng = np.random.default_rng(3)
    tenths = [int(k) for k in rng.integers(0, 9, 1500)] + [10, 9, 9, 9, 8, 10, 10]
    y = np.array([k / 10 for k in tenths])
    x = np.arange(1, len(y) + 1) * 500.0
    for level, window in ((0.9, 5), (0.5, 10), (0.9, 10)):
        exact = [
            Fraction(sum(tenths[max(0, i - window + 1) : i + 1]), 10 * min(window, i + 1))
            for i in range(len(tenths))
        ]
        hits = [x[i] for i, m in enumerate(exact) if m >= Fraction(str(level))]
        want = hits[0] if hits else 1e6  # censored at the budget
        assert stats.steps_to_threshold(x, y, level, 1e6, window) == want, (level, window)
