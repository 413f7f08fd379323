"""Our test-success curve against a reference DDPG+HER implementation's, step for step.

    python bench/reference_her.py --reference docs/reproduction/reference/push-her-pytorch-s0.csv \
        --api http://127.0.0.1:8765 --run 91 --out docs/reproduction/reference
    python bench/reference_her.py --reference ... \
        --evaluations docs/reproduction/data/evaluations.csv --run 91 --out ...   (from data/)

The reference CSV has one row per epoch (``epoch, env_steps, test_success, wall_seconds``): its
test success after ``env_steps`` training steps, measured on its own ``n_test_rollouts`` test
episodes. Ours is evaluated every ``eval_every`` training episodes; both are put on the
reference's epoch grid: ours at the same step (one evaluation, the reference's protocol) and
as the mean of our evaluations inside that epoch (less noisy). Writes ``<name>.csv`` and
``<name>.png`` and prints a Markdown summary.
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
        if np.nanmean(success[i - k + 1 : i + 1]) >= level:
            return int(steps[i])
    return None


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--reference", type=Path, required=True)
    ap.add_argument("--label", default="reference DDPG+HER")
    src = ap.add_mutually_exclusive_group(required=True)
    src.add_argument("--api")
    src.add_argument("--evaluations", type=Path)
    ap.add_argument("--run", type=int, required=True)
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--name", default=None, help="file stem (default: <reference stem>-vs-ours)")
    args = ap.parse_args()

    ref_steps, ref_success, ref_wall = read_reference(args.reference)
    if args.api:
        our_steps, our_success, our_wall = ours_from_api(args.api, args.run)
    else:
        our_steps, our_success, our_wall = ours_from_csv(args.evaluations, args.run)
    n = int(np.searchsorted(ref_steps, our_steps.max(), side="right")) if our_steps.size else 0
    ref_steps, ref_success, ref_wall = ref_steps[:n], ref_success[:n], ref_wall[:n]
    at, window = align(ref_steps, our_steps, our_success)

    args.out.mkdir(parents=True, exist_ok=True)
    stem = args.name or f"{args.reference.stem}-vs-ours"
    with (args.out / f"{stem}.csv").open("w", newline="") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(["env_steps", "reference", "ours_same_step", "ours_epoch_mean"])
        for row in zip(ref_steps, ref_success, at, window, strict=True):
            w.writerow([int(row[0]), *(("" if np.isnan(v) else f"{v:.4f}") for v in row[1:])])

    import plotly.graph_objects as go
    import plotly.io as pio

    fig = go.Figure()
    fig.add_scatter(x=ref_steps, y=ref_success, name=args.label, mode="lines+markers")
    fig.add_scatter(x=our_steps, y=our_success, name="ugarl (each evaluation)", opacity=0.35)
    fig.add_scatter(x=ref_steps, y=window, name="ugarl (mean per reference epoch)")
    fig.update_layout(
        xaxis_title="env steps", yaxis_title="test success", yaxis_range=[0, 1], width=900
    )
    pio.write_images([fig], [str(args.out / f"{stem}.png")])

    last = ref_steps > ref_steps[-1] - 100_000 if n else np.zeros(0, bool)
    print(f"machine: {machine()}; load {load()}")
    print(f"steps compared: {int(ref_steps[-1]) if n else 0:,} ({n} reference epochs)")
    print("| | reference | ugarl (same step) | ugarl (epoch mean) |")
    print("| --- | ---: | ---: | ---: |")
    print(
        f"| mean test success, last 100k steps | {np.nanmean(ref_success[last]):.3f} | "
        f"{np.nanmean(at[last]):.3f} | {np.nanmean(window[last]):.3f} |"
    )
    print(
        f"| mean test success, whole budget | {np.nanmean(ref_success):.3f} | "
        f"{np.nanmean(at):.3f} | {np.nanmean(window):.3f} |"
    )
    for level in (0.2, 0.5):
        cells = [first_step(ref_steps, y, level) for y in (ref_success, at, window)]
        shown = " | ".join("not reached" if c is None else f"{c:,}" for c in cells)
        print(f"| first step with 5-epoch mean >= {level} | {shown} |")
    ours_at = our_wall.get(int(ref_steps[-1])) if n else None
    walls = (f"{ref_wall[-1]:.0f} s" if n else "-", f"{ours_at:.0f} s" if ours_at else "-")
    print(f"| wall time to the last compared step | {walls[0]} | {walls[1]} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
