"""Statistics of a study: one number per run, a 95% bootstrap CI over seeds, a verdict.

Per-run statistics (seeds are the unit of replication, as in Agarwal et al. 2021):

- ``auc``: area under the evaluation curve (test or safe success against env steps,
  trapezoidal) divided by the steps it spans: the mean success over the budget, in [0, 1].
- ``auc_first_quarter``: the same over the evaluations within the first quarter of the budget
  (how fast a critic learns early; the paper's "faster in the early phase"); at least the
  first evaluation.
- ``steps_to_threshold``: env steps of the first evaluation at or above the threshold; runs
  that never reach it count as the budget (censored, so the mean is a lower bound).
- ``final``: mean success of the evaluations in the last 10% of the budget.
- ``chosen_goal_percentile``: the percentile of the chosen goal's sigma (bilinear in the grid
  computed at that episode's reset, i.e. after the previous episodes' training) among the
  grid's cells, averaged over the claim's episodes: 0.5 in expectation for uniform goals.
- ``obstacle_sigma_ratio``: mean sigma of the cells within 0.1 m of the obstacle over the
  mean of the others, in the run's last grid (or the claim's episode).
- ``wall_time``: seconds the run trained (its last episode's ``wall_time``).

- ``obstacle_footprint_sigma_ratio``: the same within the claim's radius of the obstacle's
  footprint (the box itself plus a margin), where the paper's Fig. 5a looks.

Tests (the registered analysis, ``studies/paper.toml [registration]``): per-seed differences
``d`` of two configs paired by seed (Student 1908 for the t-interval; Fisher 1935 and Pitman
1937 for the exact sign-flip permutation test), one-sided p-values in the claim's direction,
and Holm's (1979) step-down adjustment across the paper's claims. Bootstrap intervals
(``scipy.stats.bootstrap``, percentile method, 9,999 resamples, a fixed generator) are a
secondary column: at n = 5 they under-cover (tests/worker/study/test_stats.py simulates it).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

#: Seed values or differences: a list or a 1-D array.
Values = Sequence[float] | np.ndarray

CONFIDENCE = 0.95
RESAMPLES = 9999
OBSTACLE_RADIUS = 0.1


# --------------------------------------------------------------------------- curves


def curve(evaluations: Sequence[Mapping[str, Any]], metric: str) -> tuple[np.ndarray, np.ndarray]:
    """(env_steps, metric) of the evaluations that have the metric, in step order."""
    pts = sorted(
        (float(e["env_steps"]), float(e[metric]))
        for e in evaluations
        if e.get(metric) is not None and e.get("env_steps") is not None
    )
    if not pts:
        return np.empty(0), np.empty(0)
    x, y = np.asarray(pts).T
    return x, y


def auc(x: np.ndarray, y: np.ndarray, upto: float | None = None) -> float | None:
    """Normalised area under ``y(x)`` over the points with ``x <= upto``."""
    keep = x <= upto if upto is not None else np.ones(len(x), bool)
    x, y = x[keep], y[keep]
    if len(x) == 0:
        return None
    if len(x) == 1 or x[-1] == x[0]:
        return float(y.mean())
    return float(np.trapezoid(y, x) / (x[-1] - x[0]))


#: How far under a level a value may fall and still reach it: success rates are multiples of
#: 1 / eval_episodes, and a moving average of them, a float sum, can land just under a level it
#: equals (five evaluations averaging 0.9 gave 0.8999999999999886).
TIE = 1e-9


def reaches(values: Any, level: float) -> Any:
    """``values >= level``, a float sum's rounding ignored (:data:`TIE`)."""
    return np.asarray(values) >= level - TIE


def steps_to_threshold(
    x: np.ndarray, y: np.ndarray, threshold: float, budget: float, window: int = 1
) -> float:
    """Env steps of the first evaluation whose trailing mean over ``window`` evaluations is at
    or above ``threshold``; the budget when none is (censored: a lower bound for that run)."""
    hit = np.nonzero(reaches(moving_average(y, window), threshold))[0]
    return float(x[hit[0]]) if len(hit) else float(budget)


def final(x: np.ndarray, y: np.ndarray, budget: float) -> float | None:
    if len(x) == 0:
        return None
    keep = x > 0.9 * budget
    return float(y[keep].mean() if keep.any() else y[-1])


def moving_average(y: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last ``window`` points (fewer at the start)."""
    if window <= 1 or len(y) == 0:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    idx = np.arange(1, len(y) + 1)
    lo = np.maximum(idx - window, 0)
    return (c[idx] - c[lo]) / (idx - lo)


# --------------------------------------------------------------------------- grids


def grid_axes(extent: Sequence[float], shape: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """Cell-centre x (columns) and y (rows) of a grid record (``worker.core.grids``)."""
    x0, x1, y0, y1 = extent
    rows, cols = shape
    return np.linspace(x0, x1, cols), np.linspace(y0, y1, rows)


def bilinear(values: np.ndarray, extent: Sequence[float], x: float, y: float) -> float:
    """``values`` ([rows=y, cols=x] at the cell centres) interpolated at (x, y), clamped."""
    rows, cols = values.shape
    x0, x1, y0, y1 = extent
    fx = np.clip((x - x0) / (x1 - x0) * (cols - 1), 0, cols - 1) if x1 != x0 else 0.0
    fy = np.clip((y - y0) / (y1 - y0) * (rows - 1), 0, rows - 1) if y1 != y0 else 0.0
    c0, r0 = min(int(fx), cols - 2), min(int(fy), rows - 2)
    tx, ty = fx - c0, fy - r0
    v = values.astype(np.float64)
    top = v[r0, c0] * (1 - tx) + v[r0, c0 + 1] * tx
    bottom = v[r0 + 1, c0] * (1 - tx) + v[r0 + 1, c0 + 1] * tx
    return float(top * (1 - ty) + bottom * ty)


def percentile_of(values: np.ndarray, v: float) -> float:
    """Fraction of ``values`` below ``v`` (ties count half): the mid-rank percentile."""
    flat = values[np.isfinite(values)].astype(np.float64).ravel()
    return float(((flat < v).sum() + 0.5 * (flat == v).sum()) / flat.size)


def chosen_goal_percentile(grid: Mapping[str, Any]) -> float | None:
    goal = grid.get("goal")
    if goal is None:
        return None
    values = np.asarray(grid["values"], dtype=np.float64)
    return percentile_of(values, bilinear(values, grid["extent"], goal[0], goal[1]))


def obstacle_sigma_ratio(grid: Mapping[str, Any], radius: float = OBSTACLE_RADIUS) -> float | None:
    obstacle = grid.get("obstacle")
    if obstacle is None:
        return None
    values = np.asarray(grid["values"], dtype=np.float64)
    xs, ys = grid_axes(grid["extent"], values.shape)
    gx, gy = np.meshgrid(xs, ys)
    ox0, ox1, oy0, oy1 = obstacle
    dx = np.maximum.reduce([ox0 - gx, np.zeros_like(gx), gx - ox1])
    dy = np.maximum.reduce([oy0 - gy, np.zeros_like(gy), gy - oy1])
    near = np.hypot(dx, dy) <= radius
    if not near.any() or near.all():
        return None
    return float(values[near].mean() / values[~near].mean())


# --------------------------------------------------------------------------- intervals


@dataclass(frozen=True)
class Interval:
    """A statistic over seeds with its 95% CI; ``low``/``high`` None below 2 seeds per group."""

    estimate: float | None
    low: float | None
    high: float | None
    n: tuple[int, ...]

    def as_dict(self) -> dict[str, Any]:
        return {"estimate": self.estimate, "low": self.low, "high": self.high, "n": list(self.n)}


def _scipy_stats() -> Any:
    """scipy.stats, imported on first use (1 s: the service starts without it)."""
    from scipy import stats

    return stats


def _mean(x: np.ndarray, axis: int = -1) -> np.ndarray:
    return np.mean(x, axis=axis)


def mean_ci(values: Values, seed: int = 0, resamples: int = RESAMPLES) -> Interval:
    """Mean over seeds with a percentile-bootstrap 95% CI."""
    a = np.asarray([v for v in values if v is not None], dtype=np.float64)
    if len(a) == 0:
        return Interval(None, None, None, (0,))
    if len(a) < 2:
        return Interval(float(a.mean()), None, None, (1,))
    res = _scipy_stats().bootstrap(
        (a,),
        _mean,
        confidence_level=CONFIDENCE,
        n_resamples=resamples,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return Interval(float(a.mean()), float(ci.low), float(ci.high), (len(a),))


def mean_t_bands(columns: Sequence[Values]) -> list[Interval]:
    """Mean and 95% t-interval of each column (the points of a curve); no band below 2."""
    out = []
    for col in columns:
        a = np.asarray(col, dtype=np.float64)
        if len(a) < 2:
            out.append(Interval(float(a.mean()) if len(a) else None, None, None, (len(a),)))
            continue
        lo, hi = t_interval(a)
        out.append(Interval(float(a.mean()), lo, hi, (len(a),)))
    return out


def compare_ci(a_values: Values, b_values: Values, ratio: bool = False, seed: int = 0) -> Interval:
    """mean(a) - mean(b) (or mean(a) / mean(b)), each group resampled on its own."""
    a = np.asarray([v for v in a_values if v is not None], dtype=np.float64)
    b = np.asarray([v for v in b_values if v is not None], dtype=np.float64)
    n = (len(a), len(b))
    if min(n) == 0:
        return Interval(None, None, None, n)

    def stat(x: np.ndarray, y: np.ndarray, axis: int = -1) -> np.ndarray:
        mx, my = np.mean(x, axis=axis), np.mean(y, axis=axis)
        return mx / my if ratio else mx - my

    est = float(stat(a, b))
    if min(n) < 2:
        return Interval(est, None, None, n)
    res = _scipy_stats().bootstrap(
        (a, b),
        stat,
        confidence_level=CONFIDENCE,
        n_resamples=RESAMPLES,
        method="percentile",
        paired=False,
        rng=np.random.default_rng(seed),
    )
    ci = res.confidence_interval
    return Interval(est, float(ci.low), float(ci.high), n)


# --------------------------------------------------------------------------- tests

#: Sign-flip patterns enumerated exactly up to this n (2^16 = 65,536); beyond it a fixed
#: random sample of them (with the observed one counted, so p > 0).
EXACT_FLIPS_MAX_N = 16
RANDOM_FLIPS = 65_536


def t_interval(d: Values, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Student-t interval for the mean of ``d`` (n - 1 degrees of freedom); needs n >= 2."""
    a = np.asarray(d, dtype=np.float64)
    n = len(a)
    if n < 2:
        raise ValueError("t_interval needs at least 2 values")
    half = _scipy_stats().t.ppf(0.5 + confidence / 2, n - 1) * a.std(ddof=1) / np.sqrt(n)
    return float(a.mean() - half), float(a.mean() + half)


def t_pvalues(d: Values, reference: float = 0.0) -> tuple[float, float]:
    """One-sided p-values of the one-sample t-test of mean(d) against ``reference``:
    (H1: mean > reference, H1: mean < reference). With no spread the data decide alone."""
    a = np.asarray(d, dtype=np.float64) - reference
    n = len(a)
    if n < 2:
        raise ValueError("t_pvalues needs at least 2 values")
    m, sd = a.mean(), a.std(ddof=1)
    scale = max(1.0, float(np.abs(a).max()))
    if sd <= 1e-12 * scale:
        if abs(m) <= 1e-12 * scale:
            return 1.0, 1.0
        return (0.0, 1.0) if m > 0 else (1.0, 0.0)
    t = m / (sd / np.sqrt(n))
    dist = _scipy_stats().t(n - 1)
    return float(dist.sf(t)), float(dist.cdf(t))


def sign_flip_pvalues(d: Values, reference: float = 0.0, seed: int = 0) -> tuple[float, float]:
    """Exact sign-flip permutation test of mean(d) against ``reference``: under H0 each
    d_i - reference is symmetric about 0, so all 2^n sign patterns are equally likely.
    Returns one-sided p-values (H1: mean > reference, H1: mean < reference), each the share
    of patterns whose mean is at least (at most) the observed one, the observed included:
    the smallest possible p is 2^-n."""
    a = np.asarray(d, dtype=np.float64) - reference
    n = len(a)
    if n == 0:
        raise ValueError("sign_flip_pvalues needs at least 1 value")
    if n <= EXACT_FLIPS_MAX_N:
        codes = np.arange(2**n, dtype=np.int64)[:, None]
        signs = 1.0 - 2.0 * ((codes >> np.arange(n)) & 1)
    else:
        rng = np.random.default_rng(seed)
        signs = rng.choice([-1.0, 1.0], size=(RANDOM_FLIPS, n))
        signs[0] = 1.0
    means = signs @ a / n
    obs = a.mean()
    tol = 1e-12 * max(1.0, float(np.abs(a).max()))
    return float(np.mean(means >= obs - tol)), float(np.mean(means <= obs + tol))


def welch_interval(
    a: Values, b: Values, confidence: float = CONFIDENCE
) -> tuple[float, float, float]:
    """mean(a) - mean(b) with Welch's t-interval: (estimate, low, high); needs 2 per group."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    va, vb = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    est = float(x.mean() - y.mean())
    se = np.sqrt(va + vb)
    if se == 0:
        return est, est, est
    df = (va + vb) ** 2 / (va**2 / (len(x) - 1) + vb**2 / (len(y) - 1))
    half = _scipy_stats().t.ppf(0.5 + confidence / 2, df) * se
    return est, float(est - half), float(est + half)


def welch_pvalues(a: Values, b: Values, shift: float = 0.0) -> tuple[float, float]:
    """One-sided Welch t-test p-values of mean(a) - mean(b) against ``shift``."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    va, vb = x.var(ddof=1) / len(x), y.var(ddof=1) / len(y)
    se = np.sqrt(va + vb)
    diff = x.mean() - y.mean() - shift
    if se == 0:
        return (0.0, 1.0) if diff > 0 else (1.0, 0.0) if diff < 0 else (1.0, 1.0)
    df = (va + vb) ** 2 / (va**2 / (len(x) - 1) + vb**2 / (len(y) - 1))
    dist = _scipy_stats().t(df)
    return float(dist.sf(diff / se)), float(dist.cdf(diff / se))


def two_sample_permutation_pvalues(a: Values, b: Values, shift: float = 0.0) -> tuple[float, float]:
    """Exact permutation test of mean(a) - mean(b) against ``shift`` (every split of the
    pooled values into groups of the two sizes): one-sided p-values (greater, less)."""
    x = np.asarray(a, dtype=np.float64) - shift
    y = np.asarray(b, dtype=np.float64)
    pooled, na = np.concatenate([x, y]), len(x)
    splits = list(itertools.combinations(range(len(pooled)), na))
    if len(splits) > 200_000:
        raise ValueError(f"{len(splits)} splits: too many for the exact two-sample test")
    total = pooled.sum()
    sums = np.asarray([pooled[list(c)].sum() for c in splits])
    diffs = sums / na - (total - sums) / len(y)
    obs = x.mean() - y.mean()
    tol = 1e-12 * max(1.0, float(np.abs(pooled).max()))
    return float(np.mean(diffs >= obs - tol)), float(np.mean(diffs <= obs + tol))


def holm(pvalues: Sequence[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the input order: the i-th smallest p times
    (m - i + 1), made non-decreasing, capped at 1. Rejecting adjusted p <= alpha controls
    the family-wise error rate at alpha under any dependence."""
    p = np.asarray(pvalues, dtype=np.float64)
    m = len(p)
    order = np.argsort(p, kind="stable")
    adj = np.empty(m)
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p[i]))
        adj[i] = running
    return adj.tolist()


@dataclass(frozen=True)
class MeanTest:
    """The registered numbers for the mean of per-seed values ``d`` (differences of paired
    seeds, one-sample values, or log ratios): the estimate, the t-interval, one-sided t and
    sign-flip p-values against the claim's two references, and the bootstrap interval."""

    n: int
    estimate: float
    low: float | None
    high: float | None
    boot_low: float | None
    boot_high: float | None
    #: H1 "d above hold_reference" (the claim's direction; "below" for not_above claims).
    p_t_hold: float | None
    p_perm_hold: float | None
    #: H1 "d on the wrong side of contra_reference".
    p_t_contra: float | None
    p_perm_contra: float | None


def mean_test(
    d: Values,
    hold_reference: float,
    contra_reference: float,
    hold_above: bool = True,
    seed: int = 0,
) -> MeanTest:
    """:class:`MeanTest` of ``d``: holds-side tests of d > hold_reference (d < it when not
    ``hold_above``), contradiction-side tests of the opposite against contra_reference."""
    a = np.asarray(d, dtype=np.float64)
    n = len(a)
    if n < 2:
        est = float(a.mean()) if n else float("nan")
        return MeanTest(n, est, None, None, None, None, None, None, None, None)
    low, high = t_interval(a)
    boot = mean_ci(a.tolist(), seed)
    tg, tl = t_pvalues(a, hold_reference)
    pg, pl = sign_flip_pvalues(a, hold_reference)
    cg, cl = t_pvalues(a, contra_reference)
    qg, ql = sign_flip_pvalues(a, contra_reference)
    if hold_above:
        hold, contra = (tg, pg), (cl, ql)
    else:
        hold, contra = (tl, pl), (cg, qg)
    return MeanTest(
        n, float(a.mean()), low, high, boot.low, boot.high, hold[0], hold[1], contra[0], contra[1]
    )


def unpaired_test(
    a: Values,
    b: Values,
    hold_reference: float,
    contra_reference: float,
    hold_above: bool = True,
    seed: int = 0,
) -> MeanTest:
    """:class:`MeanTest` of mean(a) - mean(b) for groups without common seeds: Welch's
    t-interval and t-tests, the exact two-sample permutation test, the two-group bootstrap."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    n = min(len(x), len(y))
    if n < 2:
        est = float(x.mean() - y.mean()) if n else float("nan")
        return MeanTest(n, est, None, None, None, None, None, None, None, None)
    est, low, high = welch_interval(x, y)
    boot = compare_ci(x.tolist(), y.tolist(), seed=seed)
    tg, tl = welch_pvalues(x, y, hold_reference)
    pg, pl = two_sample_permutation_pvalues(x, y, hold_reference)
    cg, cl = welch_pvalues(x, y, contra_reference)
    qg, ql = two_sample_permutation_pvalues(x, y, contra_reference)
    if hold_above:
        hold, contra = (tg, pg), (cl, ql)
    else:
        hold, contra = (tl, pl), (cg, qg)
    return MeanTest(n, est, low, high, boot.low, boot.high, hold[0], hold[1], contra[0], contra[1])
