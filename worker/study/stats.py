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

Intervals: ``scipy.stats.bootstrap``, percentile method, 9,999 resamples, a fixed generator
(the report is reproducible); two-sample statistics resample each group independently.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

Verdict = Literal["holds", "contradicted", "inconclusive"]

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


def steps_to_threshold(x: np.ndarray, y: np.ndarray, threshold: float, budget: float) -> float:
    hit = np.nonzero(y >= threshold)[0]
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
    """Cell-centre x (columns) and y (rows) of a grid record (``worker.grids``)."""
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


def mean_ci(values: Sequence[float], seed: int = 0, resamples: int = RESAMPLES) -> Interval:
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


def mean_cis(
    columns: Sequence[Sequence[float]], seed: int = 0, resamples: int = RESAMPLES
) -> list[Interval]:
    """:func:`mean_ci` of many columns (the points of a curve), one bootstrap per column size."""
    out: list[Interval | None] = [None] * len(columns)
    by_n: dict[int, list[int]] = {}
    for i, col in enumerate(columns):
        by_n.setdefault(len(col), []).append(i)
    for n, idx in by_n.items():
        if n < 2:
            for i in idx:
                out[i] = mean_ci(columns[i], seed, resamples)
            continue
        arr = np.asarray([columns[i] for i in idx], dtype=np.float64)
        res = _scipy_stats().bootstrap(
            (arr,),
            _mean,
            confidence_level=CONFIDENCE,
            n_resamples=resamples,
            method="percentile",
            axis=-1,
            rng=np.random.default_rng(seed),
        )
        lows, highs = (
            np.atleast_1d(res.confidence_interval.low),
            np.atleast_1d(res.confidence_interval.high),
        )
        for k, i in enumerate(idx):
            out[i] = Interval(float(arr[k].mean()), float(lows[k]), float(highs[k]), (n,))
    return [iv for iv in out if iv is not None]


def compare_ci(
    a_values: Sequence[float], b_values: Sequence[float], ratio: bool = False, seed: int = 0
) -> Interval:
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


# --------------------------------------------------------------------------- verdicts


def pair_verdict(
    iv: Interval, expect: str, reference: float, lower_reference: float, margin: float = 0.0
) -> Verdict:
    """One interval against the rule; never "holds" on an interval that touches the reference."""
    if iv.low is None or iv.high is None:
        return "inconclusive"
    if expect == "not_above":
        if iv.low > reference:
            return "contradicted"
        return "holds" if iv.high < reference + margin else "inconclusive"
    if iv.low > reference:
        return "holds"
    if iv.high < lower_reference:
        return "contradicted"
    return "inconclusive"


def combine(verdicts: Sequence[Verdict]) -> Verdict:
    """A claim over several pairs: contradicted if one is, holds only if all do."""
    if not verdicts:
        return "inconclusive"
    if "contradicted" in verdicts:
        return "contradicted"
    return "holds" if all(v == "holds" for v in verdicts) else "inconclusive"
