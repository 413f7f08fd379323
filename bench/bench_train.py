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

Each measurement runs once per ``learner_precision`` in ``--precision`` (float32 and
bfloat16 by default), interleaved with the critics.

Usage: ``python bench/bench_train.py [--reps 3] [--steps 10000] [--only wall,floor,learning]
[--precision float32,bfloat16]``
writes ``docs/benchmarks_train.md`` and, for ``wall``, its data ``docs/benchmarks_train.json``
(what the study report's Table I reads).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import machine  # noqa: E402  (bench/common.py)

from worker.contract.config import TrainConfig  # noqa: E402
from worker.core.envs import make_task  # noqa: E402
from worker.core.reporting import NullReporter  # noqa: E402
from worker.core.train import train  # noqa: E402
from worker.study.tables import wall_table  # noqa: E402

WALL_CRITICS = ("nn", "mc_dropout", "ensemble")


def run_once(cfg: TrainConfig) -> tuple[float, float | None]:
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        result = train(cfg, Path(tmp), NullReporter())
        return time.perf_counter() - t, result.final_test_success


def bench_wall(steps: int, reps: int, precisions: list[str]) -> list[dict[str, Any]]:
    """Every (critic, precision) once per repetition, in rotating order: one row per variant
    with its runs and their median (seconds)."""
    variants = [(c, p) for p in precisions for c in WALL_CRITICS]
    times: dict[tuple[str, str], list[float]] = {v: [] for v in variants}
    for rep in range(reps):
        k = rep % len(variants)
        for critic, precision in variants[k:] + variants[:k]:
            cfg = TrainConfig(
                task="reach",
                critic=critic,
                steps=steps,
                seed=rep,
                learner_precision=precision,
            )
            wall, _ = run_once(cfg)
            times[critic, precision].append(wall)
            print(f"  wall {critic} {precision} rep {rep}: {wall:.1f} s", flush=True)
    return [
        {
            "critic": critic,
            "learner_precision": precision,
            "median_s": statistics.median(times[critic, precision]),
            "runs_s": times[critic, precision],
        }
        for critic, precision in variants
    ]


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


def bench_learning(steps: int, seeds: int, precisions: list[str]) -> str:
    rows = [
        f"| task | critic | learner_precision | test success after {steps} steps, per seed | min |",
        "| --- | --- | --- | --- | ---: |",
    ]
    for precision in precisions:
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
                        learner_precision=precision,
                    )
                    _, s = run_once(cfg)
                    succ.append(float(s or 0.0))
                    print(f"  learning {task} {critic} {precision} seed {seed}: {s}", flush=True)
                per = ", ".join(f"{s:.2f}" for s in succ)
                rows.append(f"| {task} | {critic} | {precision} | {per} | {min(succ):.2f} |")
    return "\n".join(rows)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--learning-steps", type=int, default=5_000)
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--only", default="wall,floor,learning")
    p.add_argument(
        "--precision",
        default="float32,bfloat16",
        help="comma-separated learner_precision values to compare (first = reference)",
    )
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_train.md")
    args = p.parse_args(argv)
    parts = set(args.only.split(","))
    precisions = args.precision.split(",")
    command = (
        f"python bench/bench_train.py --reps {args.reps} --steps {args.steps} "
        f"--only {args.only} --precision {args.precision}"
    )
    date = time.strftime("%Y-%m-%d %H:%M")
    sections = [
        "## Learning core: whole runs",
        "",
        f"Command: `{command}`  ",
        f"Machine: {machine()}  ",
        f"Date: {date}",
        "",
    ]
    # The data the study report reads (Table I), beside the Markdown; the table below is
    # rendered from it with the report's own function.
    data: dict[str, Any] = {
        "command": command,
        "machine": machine(),
        "date": date,
        "task": "reach",
        "steps": args.steps,
        "reference_precision": precisions[0],
        "wall": [],
    }
    if "wall" in parts:
        data["wall"] = bench_wall(args.steps, args.reps, precisions)
        sections += [
            f"### Whole-run wall time, `reach`, {args.steps} env steps",
            "",
            wall_table(data),
            "",
        ]
    med = {(r["critic"], r["learner_precision"]): r["median_s"] for r in data["wall"]}
    if "floor" in parts:
        floor = bench_floor(args.steps, med.get(("nn", precisions[0])))
        sections += ["### Simulator floor", "", floor, ""]
    if "learning" in parts:
        sections += [
            "### Learning",
            "",
            bench_learning(args.learning_steps, args.seeds, precisions),
            "",
        ]
    text = "\n".join(sections)
    args.out.write_text(text + "\n")
    if data["wall"]:
        args.out.with_suffix(".json").write_text(json.dumps(data, indent=1) + "\n")
    print(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
