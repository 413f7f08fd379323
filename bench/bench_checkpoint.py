"""Checkpoint save and load time of a whole training state (the Trainer's checkpoint/restore).

``python bench/bench_checkpoint.py [--task reach] [--critic mc_dropout] [--episodes 2000]
[--repeats 5]``: builds a Trainer (inline collector), fills its replay buffer with
``--episodes`` synthetic episodes, then times ``Trainer.checkpoint()`` (state gathering +
file write) and ``Trainer.restore()`` (file read + state loading) ``--repeats`` times each,
interleaved with the same state in the former format (numpy arrays pickled, loaded with
``weights_only=False``) as a reference; prints medians, ratios and file sizes. Neither
is on the training hot path: a checkpoint is taken every ``checkpoint_every`` episodes
and loaded once per resume.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import numpy as np
import torch

from bench.common import load, machine
from worker.contract.config import TrainConfig
from worker.core.replay import Episode
from worker.core.reporting import NullReporter
from worker.core.train import Trainer


def _gather(trainer: Trainer) -> dict:
    """The state Trainer.checkpoint() saves (without writing it)."""
    return {
        "config": trainer.cfg.model_dump(mode="json"),
        "agent": trainer.agent.state_dict(),
        "buffer": trainer.buffer.state_dict(),
        "collector": trainer.collector.state_dict(),
        "episodes": trainer.episodes,
    }


def _save_pickle(trainer: Trainer, path: Path) -> None:
    torch.save(_gather(trainer), path)  # the format before: numpy arrays pickled


def _load_pickle(trainer: Trainer, path: Path) -> None:
    state = torch.load(path, map_location="cpu", weights_only=False)
    trainer.agent.load_state_dict(state["agent"])
    trainer.buffer.load_state_dict(state["buffer"])
    trainer.collector.load_state_dict(state["collector"])


def _save_safe(trainer: Trainer, path: Path) -> None:
    trainer.checkpoint()


def _load_safe(trainer: Trainer, path: Path) -> None:
    trainer.restore(path)


#: name -> (save, load); "pickle" is the unsafe format as a reference, "safe" the one in use.
VARIANTS = {
    "pickle": (_save_pickle, _load_pickle),
    "safe": (_save_safe, _load_safe),
}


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
            path = Path(tmp) / "checkpoint.pt"
            times: dict[str, list[float]] = {k + x: [] for k in VARIANTS for x in ("", " load")}
            sizes: dict[str, int] = {}
            for _ in range(args.repeats):
                for name, (save, restore) in VARIANTS.items():  # interleaved: same drift
                    t0 = time.perf_counter()
                    save(trainer, path)
                    times[name].append(time.perf_counter() - t0)
                    sizes[name] = path.stat().st_size
                    t0 = time.perf_counter()
                    restore(trainer, path)
                    times[name + " load"].append(time.perf_counter() - t0)
        finally:
            trainer.close()
    print(f"machine: {machine()}; load {load()}")
    print(
        f"task={args.task} critic={args.critic} buffer={args.episodes} episodes "
        f"({args.episodes * T} transitions), {args.repeats} interleaved repeats"
    )
    for name in ("pickle", "safe"):
        save_ms = statistics.median(times[name]) * 1e3
        load_ms = statistics.median(times[name + " load"]) * 1e3
        print(
            f"{name:>6}: file {sizes[name] / 1e6:6.1f} MB, "
            f"save {save_ms:6.0f} ms, load {load_ms:6.0f} ms"
        )
    ratio = {
        k: statistics.median(times["safe" + k]) / statistics.median(times["pickle" + k])
        for k in ("", " load")
    }
    print(f"safe / pickle medians: save {ratio['']:.2f}x, load {ratio[' load']:.2f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
