"""Whole-run benchmarks of the learning core (issue: speed and learning targets).

Three measurements, each with the variants interleaved in one run so machine
noise hits them alike; medians are reported.

- ``wall``: whole-run wall time of ``train()`` on ``reach`` for 10,000 env
  steps with the ``nn``, ``mc_dropout`` (N=10) and ``ensemble`` (M=5) critics,
  and the ratio to ``nn``.
- ``floor``: the simulator alone for the same number of env steps (training +
  evaluation episodes) with the actor's per-step cost left out, and its share
  of the ``nn`` wall time: how close the loop is to the MuJoCo floor.
- ``learning``: test success after 5,000 env steps on ``reach`` and
  ``reach_2d`` for ``nn`` and ``mc_dropout``, 3 seeds each (target >= 0.95).

Usage: ``python bench/bench_train.py [--reps 3] [--steps 10000] [--only wall,floor,learning]``
writes ``docs/benchmarks_train.md``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import machine  # noqa: E402  (bench/common.py)

from worker.config import TrainConfig  # noqa: E402
from worker.envs import make_task  # noqa: E402
from worker.reporting import NullReporter  # noqa: E402
from worker.train import train  # noqa: E402

WALL_CRITICS = ("nn", "mc_dropout", "ensemble")


def run_once(cfg: TrainConfig) -> tuple[float, float | None]:
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        result = train(cfg, Path(tmp), NullReporter())
        return time.perf_counter() - t, result.final_test_success


def bench_wall(steps: int, reps: int) -> tuple[str, dict[str, float]]:
    times: dict[str, list[float]] = {c: [] for c in WALL_CRITICS}
    for rep in range(reps):
        for critic in WALL_CRITICS:
            cfg = TrainConfig(task="reach", critic=critic, steps=steps, seed=rep)
            wall, _ = run_once(cfg)
            times[critic].append(wall)
            print(f"  wall {critic} rep {rep}: {wall:.1f} s", flush=True)
    med = {c: statistics.median(v) for c, v in times.items()}
    rows = [
        "| critic | median wall (s) | runs (s) | ratio to nn |",
        "| --- | ---: | --- | ---: |",
    ]
    for c in WALL_CRITICS:
        runs = ", ".join(f"{t:.1f}" for t in times[c])
        rows.append(f"| {c} | {med[c]:.1f} | {runs} | {med[c] / med['nn']:.2f}x |")
    return "\n".join(rows), med


def bench_floor(steps: int, nn_wall: float | None) -> str:
    """MuJoCo stepping alone for the env steps of one run (training + evaluation)."""
    cfg = TrainConfig(task="reach", critic="nn", steps=steps)
    task = make_task(cfg)
    episodes = steps // task.max_steps
    evals = episodes // cfg.eval_every * cfg.eval_episodes
    total = (episodes + evals) * task.max_steps
    env = task.env
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1, 1, (task.max_steps, 4)).astype(np.float32)
    t = time.perf_counter()
    for _ in range(episodes + evals):
        env.reset()
        for a in actions:
            env.step(a)
    floor = time.perf_counter() - t
    task.close()
    line = (
        f"Simulator alone: {total} env steps ({episodes} training + {evals} evaluation "
        f"episodes of {task.max_steps} steps) in {floor:.1f} s = "
        f"{total / floor:.0f} steps/s on one core."
    )
    if nn_wall:
        line += f" Share of the `nn` run's median wall time: {floor / nn_wall:.0%}."
    return line


def bench_learning(steps: int, seeds: int) -> str:
    rows = [
        f"| task | critic | test success after {steps} steps, per seed | min |",
        "| --- | --- | --- | ---: |",
    ]
    for task in ("reach", "reach_2d"):
        for critic in ("nn", "mc_dropout"):
            succ = []
            for seed in range(seeds):
                cfg = TrainConfig(
                    task=task,
                    critic=critic,
                    dropout=0.1,
                    steps=steps,
                    seed=seed,
                    eval_every=steps // 50,  # one evaluation at the end
                    eval_episodes=20,
                )
                _, s = run_once(cfg)
                succ.append(float(s or 0.0))
                print(f"  learning {task} {critic} seed {seed}: {s}", flush=True)
            per = ", ".join(f"{s:.2f}" for s in succ)
            rows.append(f"| {task} | {critic} | {per} | {min(succ):.2f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--learning-steps", type=int, default=5_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--only", default="wall,floor,learning")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_train.md")
    args = p.parse_args(argv)
    parts = set(args.only.split(","))
    sections = [
        "## Learning core: whole runs",
        "",
        f"Command: `python bench/bench_train.py --reps {args.reps} --steps {args.steps} "
        f"--only {args.only}`  ",
        f"Machine: {machine()}  ",
        f"Date: {time.strftime('%Y-%m-%d %H:%M')}",
        "",
    ]
    med: dict[str, float] = {}
    if "wall" in parts:
        table, med = bench_wall(args.steps, args.reps)
        sections += [f"### Whole-run wall time, `reach`, {args.steps} env steps", "", table, ""]
    if "floor" in parts:
        sections += ["### Simulator floor", "", bench_floor(args.steps, med.get("nn")), ""]
    if "learning" in parts:
        sections += [
            "### Learning",
            "",
            bench_learning(args.learning_steps, args.seeds),
            "",
        ]
    text = "\n".join(sections)
    args.out.write_text(text + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
