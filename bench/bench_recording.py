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

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("RERUN_ANALYTICS", "0")

from common import load, machine  # noqa: E402  (bench/common.py)

from worker.contract.config import TrainConfig  # noqa: E402
from worker.contract.grids import encode_grid_values  # noqa: E402
from worker.core.collector import EvalTrace, GoalTrace  # noqa: E402
from worker.core.recording import Recorder  # noqa: E402
from worker.core.replay import Episode  # noqa: E402
from worker.core.train import train  # noqa: E402


def run_once(cfg: TrainConfig) -> tuple[float, float, int]:
    """Wall and CPU seconds of one whole run (learner and its collector child, which has
    exited when train() returns) and the size of its recording in bytes."""
    with tempfile.TemporaryDirectory() as tmp:
        t, c = time.perf_counter(), os.times()
        train(cfg, Path(tmp))
        wall, c1 = time.perf_counter() - t, os.times()
        cpu = sum(c1[:4]) - sum(c[:4])
        rec = Path(tmp) / "recording.rrd"
        return wall, cpu, rec.stat().st_size if rec.exists() else 0


def recorder_cpu_per_episode(task: str, episodes: int = 50) -> float:
    """CPU seconds the recorder spends per training episode (with its grid and one evaluation
    episode) on synthetic data of the task's sizes, merge at the checkpoint included."""
    cfg = TrainConfig(task=task, critic="mc_dropout", record="all")
    rng = np.random.default_rng(0)
    T = 100 if cfg.has_obstacle else 50
    ep = Episode(
        obs=rng.random((T + 1, 10), np.float32),
        ag=rng.random((T + 1, 3), np.float32),
        g=np.zeros((T, 3), np.float32),
        u=np.zeros((T, 4), np.float32),
        collision=rng.random(T) < 0.1,
    )
    goals = GoalTrace(rng.random((cfg.n_candidates, 3), np.float32), rng.random(cfg.n_candidates))
    values = encode_grid_values(rng.random((cfg.grid_size, cfg.grid_size)))
    ev = EvalTrace(0, 0, T, 0, rng.random((T + 1, 3)), rng.random(T) < 0.1, np.zeros(3))
    with tempfile.TemporaryDirectory() as tmp:
        rec = Recorder(cfg, Path(tmp), "bench")
        c0 = os.times()
        for i in range(episodes):
            row = {"episode": i, "env_steps": T * (i + 1), "initial_pos": [1.3, 0.75, 0.5],
                   "goal": [1.3, 0.8, 0.5], "success": 0.0, "return": -50.0}  # fmt: skip
            grid = {"episode": i, "shape": [cfg.grid_size] * 2, "extent": [1.0, 1.5, 0.4, 1.1],
                    "height": 0.5, "values_b64": values}  # fmt: skip
            rec.training_episode(row, ep, goals)
            rec.grid(grid)
            rec.evaluation_episode(ev)
        rec.checkpoint(episodes)
        c1 = os.times()
        rec.close()
    return (sum(c1[:4]) - sum(c0[:4])) / episodes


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
    cpus: dict[tuple[str, str], list[float]] = {}
    sizes: dict[str, int] = {}
    modes = {t: TrainConfig(task=t).record for t in tasks}  # each task's default
    for rep in range(args.reps):
        for task in tasks:
            for mode in ("off", modes[task]):
                cfg = TrainConfig(task=task, critic=args.critic, steps=args.steps, record=mode)
                wall, cpu, size = run_once(cfg)
                walls.setdefault((task, mode), []).append(wall)
                cpus.setdefault((task, mode), []).append(cpu)
                if mode != "off":
                    sizes[task] = size
                print(f"rep {rep} {task} record={mode}: {wall:.1f} s wall, {cpu:.1f} s CPU")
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
        "| task | record | median wall off / on (s) | wall ratio | median CPU off / on (s) "
        "| CPU ratio | runs off / on (wall s) | recording (MB) |",
        "| --- | --- | ---: | ---: | ---: | ---: | --- | ---: |",
    ]
    for task in tasks:
        off, on = walls[(task, "off")], walls[(task, modes[task])]
        m_off, m_on = statistics.median(off), statistics.median(on)
        c_off = statistics.median(cpus[(task, "off")])
        c_on = statistics.median(cpus[(task, modes[task])])
        runs = f"{', '.join(f'{w:.1f}' for w in off)} / {', '.join(f'{w:.1f}' for w in on)}"
        lines.append(
            f"| {task} | {modes[task]} | {m_off:.1f} / {m_on:.1f} | {m_on / m_off:.3f}x "
            f"| {c_off:.1f} / {c_on:.1f} | {c_on / c_off:.3f}x | {runs} | {sizes[task] / 1e6:.1f} |"
        )
    lines += [
        "",
        "The recorder alone, on synthetic episodes of the same sizes (1,000 candidates, the grid "
        "every episode, one evaluation episode, the merge at the checkpoint), against the whole "
        "run's CPU per training episode measured above:",
        "",
        "| task | recorder CPU per episode (ms) | run CPU per episode, record off (ms) | share |",
        "| --- | ---: | ---: | ---: |",
    ]
    for task in tasks:
        per = recorder_cpu_per_episode(task)
        episodes = args.steps // (100 if TrainConfig(task=task).has_obstacle else 50)
        run = statistics.median(cpus[(task, "off")]) / episodes
        lines.append(f"| {task} | {per * 1e3:.1f} | {run * 1e3:.0f} | {per / run:.1%} |")
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
