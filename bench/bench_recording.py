"""What the Rerun recording costs: whole-run wall time with ``record`` off and on.

For each task the two settings alternate (off, all, off, all, ...) so machine
drift hits both alike; medians and the ratio are reported, with the recording's
size. Target: recording adds under 5% of the wall time.

Usage: ``python bench/bench_recording.py [--reps 3] [--steps 10000]
[--tasks reach_2d,reach_obstacle_2d,reach]`` writes ``docs/benchmarks_recording.md``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from datetime import datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("RERUN_ANALYTICS", "0")

from common import load, machine  # noqa: E402  (bench/common.py)

from worker.contract.config import TrainConfig  # noqa: E402
from worker.core.train import train  # noqa: E402


def run_once(cfg: TrainConfig) -> tuple[float, int]:
    """Wall seconds of one whole run and the size of its recording in bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        train(cfg, Path(tmp))
        wall = time.perf_counter() - t
        rec = Path(tmp) / "recording.rrd"
        return wall, rec.stat().st_size if rec.exists() else 0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--critic", default="mc_dropout")
    p.add_argument("--tasks", default="reach_2d,reach_obstacle_2d,reach")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_recording.md")
    args = p.parse_args()
    tasks = args.tasks.split(",")
    walls: dict[tuple[str, str], list[float]] = {}
    sizes: dict[str, int] = {}
    modes = {t: TrainConfig(task=t).record for t in tasks}  # each task's default
    for rep in range(args.reps):
        for task in tasks:
            for mode in ("off", modes[task]):
                cfg = TrainConfig(task=task, critic=args.critic, steps=args.steps, record=mode)
                wall, size = run_once(cfg)
                walls.setdefault((task, mode), []).append(wall)
                if mode != "off":
                    sizes[task] = size
                print(f"rep {rep} {task} record={mode}: {wall:.1f} s, {size / 1e6:.1f} MB")
    lines = [
        "## Rerun recording: whole-run cost",
        "",
        f"Command: `python bench/bench_recording.py --reps {args.reps} --steps {args.steps} "
        f"--tasks {args.tasks}`  ",
        f"Machine: {machine()}  ",
        f"Date: {datetime.now():%Y-%m-%d %H:%M}, load average at the end {load()} "
        "(1, 5, 15 min; the machine may be shared)",
        "",
        f"Critic `{args.critic}`, {args.steps} env steps, each task's default `record` mode "
        "against `off`, alternating.",
        "",
        "| task | record | median wall off (s) | median wall on (s) | ratio | runs off / on (s) "
        "| recording (MB) |",
        "| --- | --- | ---: | ---: | ---: | --- | ---: |",
    ]
    for task in tasks:
        off, on = walls[(task, "off")], walls[(task, modes[task])]
        m_off, m_on = statistics.median(off), statistics.median(on)
        runs = f"{', '.join(f'{w:.1f}' for w in off)} / {', '.join(f'{w:.1f}' for w in on)}"
        lines.append(
            f"| {task} | {modes[task]} | {m_off:.1f} | {m_on:.1f} | {m_on / m_off:.3f}x | {runs} "
            f"| {sizes[task] / 1e6:.1f} |"
        )
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
