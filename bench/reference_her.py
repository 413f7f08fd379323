"""Our test-success curve against a reference DDPG+HER implementation's, step for step.

    python bench/reference_her.py --reference docs/reproduction/reference/push-her-pytorch-s0.csv \
        --api http://127.0.0.1:8765 --run 91:ugarl --run 112:"ugarl float32" \
        --out docs/reproduction/reference
    python bench/reference_her.py --reference ... \
        --evaluations docs/reproduction/data/evaluations.csv --run 91 --out ...   (from data/)

The reference CSV has one row per epoch (``epoch, env_steps, test_success, wall_seconds``): its
test success after ``env_steps`` training steps, measured on its own ``n_test_rollouts`` test
episodes. Ours is evaluated every ``eval_every`` training episodes; each of our runs is put on
the reference's epoch grid: at the same step (one evaluation, the reference's protocol) and
as the mean of its evaluations inside that epoch (less noisy). Writes ``<name>.csv`` and
``<name>.png`` and prints a Markdown summary: test success over each half of the reference's
budget with a Wilson interval over test episodes, the first step where 5 epochs average 0.2,
0.5 and 0.9, and the wall time. ``--window STEPS``: success over windows of that many steps
up to the longest run, the grid extended past the reference's budget (a run continued
further than the reference was run).
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from bench.common import load, machine


def read_reference(path: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rows = list(csv.DictReader(path.open()))
    steps = np.array([int(r["env_steps"]) for r in rows])
    success = np.array([float(r["test_success"]) for r in rows])
    wall = np.array([float(r.get("wall_seconds") or "nan") for r in rows])
    return steps, success, wall


Curve = tuple[np.ndarray, np.ndarray, dict[int, float]]


def ours_from_api(api: str, run: int) -> Curve:
    """Our evaluations (steps, success) and the wall time at each episode's end step."""
    import httpx

    with httpx.Client(base_url=api.rstrip("/") + "/api", timeout=60) as c:
        m = c.get(f"/runs/{run}/metrics").raise_for_status().json()
    ev = m["evaluations"]
    wall = {int(e["env_steps"]): float(e["wall_time"]) for e in m["episodes"]}
    return (
        np.array([e["env_steps"] for e in ev]),
        np.array([float(e["test_success"]) for e in ev]),
        wall,
    )


def ours_from_csv(path: Path, run: int) -> Curve:
    ev = [r for r in csv.DictReader(path.open()) if int(r["run_id"]) == run]
    return (
        np.array([int(e["env_steps"]) for e in ev]),
        np.array([float(e["test_success"]) for e in ev]),
        {},
    )


def align(
    ref_steps: np.ndarray, our_steps: np.ndarray, our_success: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Ours at each reference step (nan if not evaluated there) and our mean inside its epoch."""
    at = np.full(len(ref_steps), np.nan)
    window = np.full(len(ref_steps), np.nan)
    lo = 0
    for i, s in enumerate(ref_steps):
        hit = our_success[our_steps == s]
        if hit.size:
            at[i] = hit[0]
        inside = (our_steps > lo) & (our_steps <= s)
        if inside.any():
            window[i] = our_success[inside].mean()
        lo = s
    return at, window


def first_step(steps: np.ndarray, success: np.ndarray, level: float, k: int = 5) -> int | None:
    """First step where the moving average over ``k`` epochs reaches ``level``."""
    for i in range(k - 1, len(success)):
        w = success[i - k + 1 : i + 1]
        if np.isfinite(w).any() and np.nanmean(w) >= level:
            return int(steps[i])
    return None


def window_rate(
    steps: np.ndarray, success: np.ndarray, episodes: int, lo: int, hi: int
) -> tuple[float, float, float]:
    """Test success over evaluations in (lo, hi] with a Wilson 95% interval over test episodes.

    The interval covers the test-episode noise of this one run (its policies fixed), not
    the spread over seeds.
    """
    from scipy.stats import binomtest

    k = (steps > lo) & (steps <= hi)
    n = int(k.sum()) * episodes
    wins = round(float(success[k].sum()) * episodes)
    if n == 0:
        return float("nan"), float("nan"), float("nan")
    ci = binomtest(wins, n).proportion_ci(method="wilson")
    return wins / n, ci.low, ci.high


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", type=Path, required=True)
    ap.add_argument("--label", default="reference DDPG+HER")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--api")
    src.add_argument("--evaluations", type=Path)
    ap.add_argument(
        "--run", action="append", required=True, metavar="ID[:LABEL]", help="repeatable"
    )
    ap.add_argument("--episodes", type=int, default=10, help="test episodes per evaluation")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--name", default=None, help="file stem (default: <reference stem>-vs-ours)")
    ap.add_argument(
        "--window",
        type=int,
        default=None,
        metavar="STEPS",
        help="success over windows of STEPS up to the longest run (default: the two halves of "
        "the reference's budget); runs longer than the reference extend the grid beyond it",
    )
    args = ap.parse_args()

    ref_steps, ref_success, ref_wall = read_reference(args.reference)
    runs = []
    for spec in args.run:
        rid, _, label = spec.partition(":")
        curve = (
            ours_from_api(args.api, int(rid))
            if args.api
            else ours_from_csv(args.evaluations, int(rid))
        )
        runs.append((label or f"ugarl run {rid}", curve))
    # The reference's epoch grid, extended past its budget when one of our runs is longer.
    last = int(ref_steps[-1])
    epoch = int(ref_steps[1] - ref_steps[0]) if len(ref_steps) > 1 else last
    top = max([last, *(int(c[0].max()) for _, c in runs if c[0].size)])
    grid = np.concatenate([ref_steps, np.arange(last + epoch, top + 1, epoch)]).astype(int)
    ref_on_grid = np.full(len(grid), np.nan)
    ref_on_grid[: len(ref_steps)] = ref_success
    at_win = [align(grid, c[0], c[1]) for _, c in runs]

    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.name or f"{args.reference.stem}-vs-ours"
    with (args.out / f"{stem}.csv").open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        head = ["env_steps", "reference"]
        for label, _ in runs:
            head += [f"{label} (same step)", f"{label} (epoch mean)"]
        w.writerow(head)
        for i, step in enumerate(grid):
            cells = [ref_on_grid[i], *(v[i] for at, win in at_win for v in (at, win))]
            w.writerow([int(step), *("" if np.isnan(v) else f"{v:.4f}" for v in cells)])

    import plotly.graph_objects as go
    import plotly.io as pio

    fig = go.Figure()
    fig.add_scatter(x=ref_steps, y=ref_success, name=args.label, mode="lines+markers")
    for (label, _), (_, win) in zip(runs, at_win, strict=True):
        fig.add_scatter(x=grid, y=win, name=f"{label} (mean per reference epoch)")
    fig.update_layout(
        xaxis_title="env steps", yaxis_title="test success", yaxis_range=[0, 1], width=900
    )
    pio.write_images([fig], [str(args.out / f"{stem}.png")])

    print(f"machine: {machine()}; load {load()}")
    print(f"reference: {len(ref_steps)} epochs, {last:,} steps")
    curves = [(args.label, ref_steps, ref_success)]
    curves += [(label, c[0], c[1]) for label, c in runs]
    print("| steps | " + " | ".join(c[0] for c in curves) + " |")
    print("| --- |" + " ---: |" * len(curves))
    if args.window:
        edges = list(range(0, top + 1, args.window))
        windows = list(zip(edges, [*edges[1:], top][: len(edges)], strict=True))
        windows = [(lo, hi) for lo, hi in windows if hi > lo]
    else:
        windows = [(0, last // 2), (last // 2, last)]
    for lo, hi in windows:
        cells = []
        for _, st, y in curves:
            if not st.size or st.max() <= lo:
                cells.append("not run")
                continue
            rate, low, high = window_rate(st, y, args.episodes, lo, hi)
            reached = st.max() >= hi
            cells.append(f"{rate:.3f} [{low:.3f}, {high:.3f}]" + ("" if reached else " (partial)"))
        print(f"| test success over ({lo:,}, {hi:,}] | " + " | ".join(cells) + " |")
    for level in (0.2, 0.5, 0.9):
        cells = [first_step(ref_steps, ref_success, level)]
        cells += [first_step(grid, win, level) for _, win in at_win]
        shown = " | ".join("not reached" if c is None else f"{c:,}" for c in cells)
        print(f"| first step with 5-epoch mean >= {level} | {shown} |")
    walls = [f"{ref_wall[-1]:.0f} s"]
    walls += [f"{c[2][last]:.0f} s" if last in c[2] else "-" for _, c in runs]
    print(f"| wall time at {last:,} steps | " + " | ".join(walls) + " |")
    if top > last:
        ends = ["not run"] + [
            f"{c[2][int(c[0].max())]:.0f} s at {int(c[0].max()):,}"
            if int(c[0].max()) in c[2]
            else "-"
            for _, c in runs
        ]
        print("| wall time at the run's end | " + " | ".join(ends) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
