"""Learning curves across seeds: alignment on env steps, mean, std, bootstrap CI.

Everything is vectorised numpy over one SQL query. The maths (``docs/api.md``):

1. per run: points (env_steps, value) with null values dropped, sorted by
   env steps; optionally a trailing moving average over the last ``smooth``
   points (fewer at the start);
2. per group: x = the union of its runs' env-step points; a run's value at x
   is its value at its last point <= x, defined from its first to its last
   point (a shorter or unfinished run does not extend past its data); ``n`` is
   how many runs are defined at x;
3. ``mean``; ``std`` the sample standard deviation (ddof = 1; 0 when n = 1);
   ``ci_low``/``ci_high`` the 2.5/97.5 percentiles (numpy's linear
   interpolation) of 1000 bootstrap means. The bootstrap is seeded per group
   (``numpy.random.default_rng(0)``): for each distinct set of contributing
   runs (in ``numpy.unique`` order of the validity pattern) with k members it
   draws ``counts = rng.multinomial(k, [1/k] * k, size=1000)`` -- k draws with
   replacement -- and the resampled means are ``counts @ values / k``.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from sqlalchemy.orm import Session

from backend.db import json_number_sql, raw_rows
from backend.errors import Invalid, NotFound
from worker.contract.config import TrainConfig

#: Episode metrics read from the stored JSON (no real column).
JSON_EPISODE_METRICS = (
    "score_mean",
    "score_std",
    "score_min",
    "score_max",
    "score_chosen",
    "wall_time",
)
#: metric -> SQL expression. Real columns where they exist, else the stored JSON (None here,
#: the engine's JSON operator at query time).
EPISODE_METRICS: dict[str, str | None] = {
    "success": "success",
    "return": '"return"',
    "critic_loss": "critic_loss",
    "actor_loss": "actor_loss",
    "q_mean": "q_mean",
    "sigma_mean": "sigma_mean",
    "collisions": "collisions",
    **dict.fromkeys(JSON_EPISODE_METRICS),
}
EVAL_METRICS: dict[str, str] = {
    "test_success": "test_success",
    "safe_success": "safe_success",
    "test_return": "test_return",
}
METRICS: tuple[str, ...] = (*EVAL_METRICS, *EPISODE_METRICS)

N_BOOT = 1000
BOOT_SEED = 0
MAX_COMPARE_RUNS = 500


@dataclass
class Series:
    run: int
    seed: int
    name: str
    x: np.ndarray
    y: np.ndarray


def load_points(
    session: Session, run_ids: Sequence[int], metric: str
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """(env_steps, values) per run for ``metric``, from one query."""
    expr: str | None
    if metric in EVAL_METRICS:
        table, expr, order = "eval_metrics", EVAL_METRICS[metric], "epoch"
    elif metric in EPISODE_METRICS:
        table, expr, order = "episode_metrics", EPISODE_METRICS[metric], "episode"
        if expr is None:
            expr = json_number_sql(session.get_bind().dialect.name, "data", metric)
    else:
        raise Invalid.at(
            ["query", "metric"], f"unknown metric {metric!r}; one of {', '.join(METRICS)}"
        )
    marks = ",".join("?" * len(run_ids))
    # `expr` comes from the fixed tables above, never from the request.
    sql = (
        f"SELECT run_id, env_steps, {expr} AS v FROM {table} "
        f"WHERE run_id IN ({marks}) AND {expr} IS NOT NULL ORDER BY run_id, {order}"
    )
    rows = raw_rows(session, sql, tuple(run_ids))
    out: dict[int, tuple[np.ndarray, np.ndarray]] = {
        rid: (np.empty(0), np.empty(0)) for rid in run_ids
    }
    if not rows:
        return out
    # fromiter over the flattened tuples skips np.array's per-row type inference.
    flat = itertools.chain.from_iterable(rows)
    arr = np.fromiter(flat, dtype=np.float64, count=3 * len(rows)).reshape(-1, 3)
    ids = arr[:, 0].astype(np.int64)
    bounds = np.flatnonzero(np.diff(ids)) + 1
    for chunk in np.split(arr, bounds):
        rid = int(chunk[0, 0])
        x, y = chunk[:, 1], chunk[:, 2]
        by_x = np.argsort(x, kind="stable")
        out[rid] = (x[by_x], y[by_x])
    return out


def trailing_mean(y: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` points at every point (fewer at the start)."""
    if window <= 1 or y.size == 0:
        return y
    c = np.concatenate(([0.0], np.cumsum(y)))
    i = np.arange(1, y.size + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def align(series: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Union of x points and a [runs, points] value matrix (NaN where a run is undefined)."""
    xs_list = [x for x, _ in series if x.size]
    xs = np.unique(np.concatenate(xs_list)) if xs_list else np.empty(0)
    values = np.full((len(series), xs.size), np.nan)
    for i, (x, y) in enumerate(series):
        if not x.size:
            continue
        idx = np.searchsorted(x, xs, side="right") - 1
        ok = (idx >= 0) & (xs <= x[-1])
        values[i, ok] = y[idx[ok]]
    return xs, values


def aggregate(
    values: np.ndarray, n_boot: int = N_BOOT, seed: int = BOOT_SEED
) -> dict[str, np.ndarray]:
    """mean, std (ddof 1), bootstrap 95% CI and n over axis 0 of a NaN-padded matrix."""
    valid = ~np.isnan(values)
    n = valid.sum(axis=0)
    filled = np.where(valid, values, 0.0)
    safe_n = np.maximum(n, 1)
    mean = filled.sum(axis=0) / safe_n
    dev = np.where(valid, values - mean, 0.0)
    std = np.sqrt((dev**2).sum(axis=0) / np.maximum(n - 1, 1))
    std[n <= 1] = 0.0
    mean[n == 0] = np.nan
    lo = np.full(values.shape[1], np.nan)
    hi = np.full(values.shape[1], np.nan)
    rng = np.random.default_rng(seed)
    if values.shape[1]:
        patterns, inverse = _unique_rows(valid.T)
        for p, pattern in enumerate(patterns):
            members = np.flatnonzero(pattern)
            k = members.size
            if k == 0:
                continue
            cols = np.flatnonzero(inverse == p)
            counts = rng.multinomial(k, np.full(k, 1.0 / k), size=n_boot)
            lo[cols], hi[cols] = bootstrap_percentiles(
                counts, values[np.ix_(members, cols)], (2.5, 97.5)
            )
    return {"mean": mean, "std": std, "ci_low": lo, "ci_high": hi, "n": n}


def _unique_rows(a: np.ndarray, return_counts: bool = False) -> Any:
    """``np.unique(a, axis=0, return_inverse=True[, return_counts])`` for small non-negative ints.

    Rows are encoded as one int64 each (first column most significant, so the
    order is numpy's lexicographic row order) and a 1-D unique replaces the
    much slower row-wise one; wide rows fall back to numpy.
    """
    a = np.asarray(a, dtype=np.int64)
    base = int(a.max(initial=0)) + 1
    if a.ndim != 2 or a.shape[1] == 0 or a.shape[1] * math.log2(max(base, 2)) > 62:
        if return_counts:
            rows, inverse, counts = np.unique(a, axis=0, return_inverse=True, return_counts=True)
            return rows, np.asarray(inverse).ravel(), counts
        rows, inverse = np.unique(a, axis=0, return_inverse=True)
        return rows, np.asarray(inverse).ravel()
    weights = base ** np.arange(a.shape[1] - 1, -1, -1, dtype=np.int64)
    codes = a @ weights
    if return_counts:
        _, index, inverse, counts = np.unique(
            codes, return_index=True, return_inverse=True, return_counts=True
        )
        return a[index], inverse.ravel(), counts
    _, index, inverse = np.unique(codes, return_index=True, return_inverse=True)
    return a[index], inverse.ravel()


def bootstrap_percentiles(
    counts: np.ndarray, values: np.ndarray, qs: Sequence[float]
) -> np.ndarray:
    """``np.percentile(counts @ values / k, qs, axis=0)``, faster.

    counts [B, k] (multinomial draws), values [k, C] -> [len(qs), C]. With few
    runs most of the B draws repeat (k = 5 seeds have only 126 distinct count
    vectors), so the percentiles are read off the sorted distinct means with
    their multiplicities: the same numbers as sorting all B means. With many
    runs all B means are sorted per column (numpy's SIMD sort beats
    ``np.percentile``'s partition here). Float matmuls throughout: an integer
    operand would leave BLAS.
    """
    n_boot, k = counts.shape
    cols = values.shape[1]
    rows = np.arange(cols)
    # Distinct count vectors of k draws: C(2k - 1, k) = 126 for k = 5, 462 for k = 6.
    if math.comb(2 * k - 1, k) > n_boot // 4:
        draws = values.T @ counts.T.astype(np.float64) / k  # [C, B], each column's draws contiguous
        draws.sort(axis=1)

        def rank(r: int) -> np.ndarray:
            return draws[:, r]

    else:
        unique, _, mult = _unique_rows(counts, return_counts=True)
        means = values.T @ unique.T.astype(np.float64) / k  # [C, U]
        order = np.argsort(means, axis=1)  # ties are equal values: any order gives the same result
        sorted_means = np.take_along_axis(means, order, axis=1)
        # cum[c, j]: how many of the B draws are <= the j-th smallest distinct mean of column c.
        cum = np.cumsum(mult[order], axis=1)

        def rank(r: int) -> np.ndarray:
            return sorted_means[rows, (cum <= r).sum(axis=1)]

    out = np.empty((len(qs), cols))
    for i, q in enumerate(qs):
        # numpy's default ("linear"): interpolate between ranks floor(pos) and floor(pos) + 1.
        pos = q / 100 * (n_boot - 1)
        r = int(np.floor(pos))
        frac = pos - r
        below, above = rank(r), rank(min(r + 1, n_boot - 1))
        out[i] = below + (above - below) * frac
    return out


def _key_json(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def _label(key: dict[str, Any], task: str | None, critic: str | None) -> str:
    if key:
        return ", ".join(f"{k}={v}" for k, v in key.items())
    return "/".join(x for x in (task, critic) if x) or "all runs"


def _tolist(a: np.ndarray) -> list[float | None]:
    return [None if v != v else v for v in a.tolist()]  # v != v: NaN


def compare(
    session: Session,
    run_ids: Sequence[int],
    metric: str,
    group_by: Sequence[str] | None,
    smooth: int,
    band: str,
) -> dict[str, Any]:
    """The ``GET /api/compare`` response."""
    if not run_ids:
        raise Invalid.at(["query", "runs"], "give runs=1,2,3 or sweep_id")
    if len(run_ids) > MAX_COMPARE_RUNS:
        raise Invalid.at(["query", "runs"], f"at most {MAX_COMPARE_RUNS} runs")
    for field in group_by or ():
        if field not in TrainConfig.model_fields:
            raise Invalid.at(["query", "group_by"], f"unknown config field {field!r}")
    run_ids = list(dict.fromkeys(run_ids))
    marks = ",".join("?" * len(run_ids))
    meta = raw_rows(
        session,
        f"SELECT id, name, config FROM runs WHERE id IN ({marks}) ORDER BY id",
        tuple(run_ids),
    )
    found = {row[0] for row in meta}
    missing = [r for r in run_ids if r not in found]
    if missing:
        raise NotFound(f"runs not found: {', '.join(map(str, missing))}")
    configs = {rid: json.loads(cfg) for rid, _, cfg in meta}
    names = {rid: name for rid, name, _ in meta}

    if group_by is None:
        # Default: the config fields that differ between the runs, except the seed.
        fields = sorted({k for c in configs.values() for k in c} - {"seed"})
        group_by = [f for f in fields if len({_key_json(c.get(f)) for c in configs.values()}) > 1]

    points = load_points(session, run_ids, metric)
    groups: dict[str, list[int]] = {}
    for rid in sorted(found):
        key = {f: configs[rid].get(f) for f in group_by}
        groups.setdefault(_key_json(key), []).append(rid)

    out_groups = []
    for key_json, rids in groups.items():
        key = json.loads(key_json)
        key = {f: key[f] for f in group_by}
        series = []
        for rid in rids:
            x, y = points[rid]
            series.append(
                Series(
                    rid, int(configs[rid].get("seed", 0)), names[rid], x, trailing_mean(y, smooth)
                )
            )
        xs, values = align([(s.x, s.y) for s in series])
        agg = aggregate(values)
        tasks = {configs[r].get("task") for r in rids}
        critics = {configs[r].get("critic") for r in rids}
        task = next(iter(tasks)) if len(tasks) == 1 else None
        critic = next(iter(critics)) if len(critics) == 1 else None
        out_groups.append(
            {
                "key": key,
                "label": _label(key, task, critic),
                "task": task,
                "runs": rids,
                "env_steps": xs.astype(np.int64).tolist(),
                "mean": _tolist(agg["mean"]),
                "std": _tolist(agg["std"]),
                "ci_low": _tolist(agg["ci_low"]),
                "ci_high": _tolist(agg["ci_high"]),
                "n": agg["n"].astype(np.int64).tolist(),
                "seeds": [
                    {
                        "run": s.run,
                        "seed": s.seed,
                        "name": s.name,
                        "env_steps": s.x.astype(np.int64).tolist(),
                        "values": _tolist(s.y),
                    }
                    for s in series
                ],
            }
        )
    return {
        "metric": metric,
        "group_by": list(group_by),
        "smooth": smooth,
        "band": band,
        "groups": out_groups,
    }
