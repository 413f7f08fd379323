"""Checkpoint save and load time of a whole training state (the Trainer's checkpoint/restore).

``python bench/bench_checkpoint.py [--task reach] [--critic mc_dropout] [--episodes 2000]
[--repeats 5]``: builds a Trainer (inline collector), fills its replay buffer with
``--episodes`` synthetic episodes, then times ``Trainer.checkpoint()`` (state gathering +
file write) and ``Trainer.restore()`` (file read + state loading) ``--repeats`` times each;
prints the medians and the file size. Neither is on the training hot path: a checkpoint is
taken every ``checkpoint_every`` episodes and loaded once per resume.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np  # noqa: E402

from bench.common import load, machine  # noqa: E402
from worker.config import TrainConfig  # noqa: E402
from worker.replay import Episode  # noqa: E402
from worker.reporting import NullReporter  # noqa: E402
from worker.train import Trainer  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="reach")
    p.add_argument("--critic", default="mc_dropout")
    p.add_argument("--episodes", type=int, default=2000, help="episodes in the replay buffer")
    p.add_argument("--repeats", type=int, default=5)
    args = p.parse_args(argv)

    cfg = TrainConfig(task=args.task, critic=args.critic, pipeline=False, seed=0)
    with tempfile.TemporaryDirectory() as tmp:
        trainer = Trainer(cfg, Path(tmp), NullReporter())
        try:
            rng = np.random.default_rng(0)
            b = trainer.buffer
            T = b.T
            for _ in range(args.episodes):
                b.store(
                    Episode(
                        obs=rng.normal(size=(T + 1, b.obs.shape[-1])).astype(np.float32),
                        ag=rng.normal(size=(T + 1, b.ag.shape[-1])).astype(np.float32),
                        g=rng.normal(size=(T, b.g.shape[-1])).astype(np.float32),
                        u=rng.uniform(-1, 1, (T, b.u.shape[-1])).astype(np.float32),
                        collision=np.zeros(T, bool),
                    )
                )
            trainer.episodes = args.episodes
            saves, loads = [], []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                trainer.checkpoint()
                saves.append(time.perf_counter() - t0)
                t0 = time.perf_counter()
                trainer.restore(Path(tmp) / "checkpoint.pt")
                loads.append(time.perf_counter() - t0)
            size = (Path(tmp) / "checkpoint.pt").stat().st_size
        finally:
            trainer.close()
    print(f"machine: {machine()}; load {load()}")
    print(
        f"task={args.task} critic={args.critic} buffer={args.episodes} episodes "
        f"({args.episodes * T} transitions), file {size / 1e6:.1f} MB, {args.repeats} repeats"
    )
    print(
        f"save median {statistics.median(saves) * 1e3:.0f} ms, "
        f"load median {statistics.median(loads) * 1e3:.0f} ms"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
