"""Env steps per second of each task with random actions (the simulator bounds training speed).

Usage: ``OMP_NUM_THREADS=1 python -m worker.core.envs.bench [--steps N] [--repeats R] [task ...]``.
Prints the best of ``R`` timings of ``N`` steps (resets at the horizon included), in CPU
time of this process so that other load on a shared machine disturbs the figure less.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from worker.contract.config import TrainConfig
from worker.core.envs import make_task


def steps_per_second(task_name: str, steps: int = 2000, repeats: int = 3) -> float:
    """Best-of-``repeats`` env steps per CPU second of ``task_name`` with random actions."""
    task = make_task(TrainConfig(task=task_name))
    env = task.env
    actions = np.random.default_rng(0).uniform(-1, 1, (steps, 4)).astype(np.float32)
    best = 0.0
    for _ in range(repeats):
        env.reset(seed=0)
        t0 = time.process_time()
        for a in actions:
            _, _, term, trunc, _ = env.step(a)
            if term or trunc:
                env.reset()
        best = max(best, steps / max(time.process_time() - t0, 1e-9))
    task.close()
    return best


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("tasks", nargs="*", default=["reach", "reach_2d", "reach_obstacle"])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--repeats", type=int, default=3)
    args = p.parse_args()
    for name in args.tasks:
        print(f"{name:18s} {steps_per_second(name, args.steps, args.repeats):7.0f} steps/s")


if __name__ == "__main__":
    main()
