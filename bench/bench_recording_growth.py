"""What one checkpoint's recording step costs as a long run's recording grows.

At each checkpoint the recorder appends the closed segment to ``recording.rrd``.
Until 2026-12-21 it did so with ``rerun rrd merge``, which decodes every message of
the recording; now with ``rerun rrd route``, which copies messages without decoding
them. Both are timed here side by side on the same files, alternating, at several
sizes of a recording written by the real :class:`Recorder` with what a Push run at
its defaults logs per checkpoint interval (``record=evaluations``: the training
episodes' scalars, five evaluations of ten episodes with gripper and object paths).
CPU is the ``rerun`` child's user + system time; wall is the call's.

Usage: ``python bench/bench_recording_growth.py [--checkpoints 400] [--reps 3]`` writes
``docs/benchmarks_recording_growth.md`` (400 checkpoints = a 1,000,000-step Push run).
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from datetime import datetime
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("RERUN_ANALYTICS", "0")
# A run logs over minutes, so its batcher flushes chunks of ~2 rows (1.97 in a study Push
# run's segment, `rerun rrd stats`); logged in a burst here, rows would pack into a few big
# chunks and the file would be several times smaller than a real one.
os.environ.setdefault("RERUN_FLUSH_NUM_ROWS", "2")

from common import load, machine  # noqa: E402  (bench/common.py)

from worker.contract.config import TrainConfig  # noqa: E402
from worker.core import recording  # noqa: E402
from worker.core.collector import EvalTrace  # noqa: E402
from worker.core.recording import Recorder, _rrd  # noqa: E402
from worker.core.replay import Episode  # noqa: E402


def log_interval(rec: Recorder, cfg: TrainConfig, first: int, rng: np.random.Generator) -> None:
    """What a Push run records between two checkpoints (episodes ``first`` onwards)."""
    T = 50
    ep = Episode(
        obs=rng.random((T + 1, 25), np.float32),
        ag=rng.random((T + 1, 3), np.float32),
        g=np.zeros((T, 3), np.float32),
        u=np.zeros((T, 4), np.float32),
        collision=np.zeros(T, bool),
    )
    for i in range(first, first + cfg.checkpoint_every):
        row = {"episode": i, "env_steps": T * (i + 1), "success": 0.0, "return": -50.0}
        row |= {"critic_loss": 0.1, "actor_loss": 1.0, "q_mean": -5.0, "sigma_mean": 0.02}
        rec.training_episode(row, ep, None)
        if (i + 1) % cfg.eval_every == 0:
            epoch = (i + 1) // cfg.eval_every - 1
            rec.evaluation({"episode": i, "env_steps": T * (i + 1), "test_success": 0.5})
            for k in range(cfg.eval_episodes):
                pos = rng.random((T + 1, 6))
                rec.evaluation_episode(EvalTrace(epoch, k, i, T * (i + 1), pos,
                                                 np.zeros(T, bool), np.zeros(3)))  # fmt: skip


def child_cpu(call: Callable[[], None]) -> tuple[float, float]:
    """(wall, CPU of the waited-for children) of ``call``."""
    c0, t0 = os.times(), time.perf_counter()
    call()
    c1 = os.times()
    return time.perf_counter() - t0, (c1.children_user + c1.children_system) - (
        c0.children_user + c0.children_system
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoints", type=int, default=400)
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_recording_growth.md")
    args = p.parse_args()
    cfg = TrainConfig(task="push", critic="mc_dropout")
    marks = sorted({max(1, args.checkpoints * k // 8) for k in (1, 2, 4, 8)})
    rng = np.random.default_rng(0)
    rows = []
    real_append = recording.append
    with tempfile.TemporaryDirectory() as tmp:
        saved: list[Path] = []

        def keep(segment: Path, dest: Path) -> None:
            """The recorder's own append, keeping its inputs at a mark."""
            if saved == []:
                for name, src in (("base.rrd", dest), ("segment.rrd", segment)):
                    saved.append(Path(tmp) / name)
                    shutil.copyfile(src, saved[-1])
            real_append(segment, dest)

        out = Path(tmp) / "run"
        rec = Recorder(cfg, out, "growth")
        for c in range(1, args.checkpoints + 1):
            log_interval(rec, cfg, (c - 1) * cfg.checkpoint_every, rng)
            recording.append = keep if c in marks else real_append  # type: ignore[assignment]
            rec.checkpoint(c * cfg.checkpoint_every)
            if c not in marks:
                continue
            base, segment = saved
            size = base.stat().st_size
            got: dict[str, list[tuple[float, float]]] = {"merge": [], "route": []}
            for _ in range(args.reps):
                for how in ("merge", "route"):
                    dest = Path(tmp) / f"{how}.rrd"
                    argv = (how, str(base), str(segment), "-o", str(dest))
                    got[how].append(child_cpu(lambda a=argv: _rrd(*a)))
                    dest.unlink()
            saved.clear()
            rows.append((c, size, got))
            print(c, f"{size / 1e6:.1f} MB",
                  {h: [f"{w:.2f}/{u:.2f}" for w, u in v] for h, v in got.items()})  # fmt: skip
        recording.append = real_append
        rec.close()

    def med(v: list[tuple[float, float]], i: int) -> float:
        return statistics.median(x[i] for x in v)

    lines = [
        "## Rerun recording: one checkpoint's append as the recording grows",
        "",
        f"Command: `python bench/bench_recording_growth.py --checkpoints {args.checkpoints} "
        f"--reps {args.reps}`  ",
        f"Machine: {machine()}  ",
        f"Date: {datetime.now():%Y-%m-%d %H:%M}, load average at the end {load()} (1, 5, 15 min)",
        "",
        f"A Push run's recording at its defaults (`record=evaluations`, a checkpoint every "
        f"{cfg.checkpoint_every} episodes = {cfg.checkpoint_every * 50:,} steps; "
        f"{args.checkpoints} checkpoints = {args.checkpoints * cfg.checkpoint_every * 50:,} "
        "steps), written by the real `Recorder`. At each mark the recording before the "
        "checkpoint and that interval's segment are combined by `rrd merge` (before) and by "
        f"`rrd route` (now), alternating, {args.reps} reps; medians.",
        "",
        "| checkpoint | steps | recording (MB) | merge wall / CPU (s) | route wall / CPU (s) "
        "| wall ratio |",
        "| ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for c, size, got in rows:
        mw, mc, rw, rc = (
            med(got["merge"], 0),
            med(got["merge"], 1),
            med(got["route"], 0),
            med(got["route"], 1),
        )
        lines.append(
            f"| {c} | {c * cfg.checkpoint_every * 50:,} | {size / 1e6:.1f} | {mw:.2f} / {mc:.2f} "
            f"| {rw:.2f} / {rc:.2f} | {mw / rw:.1f}x |"
        )
    # Both grow linearly with the recording: over a run, the sum is about n/2 times the last.
    last = rows[-1][2]
    n = rows[-1][0]
    lines += [
        "",
        f"Over the whole run (both costs grow linearly with the recording, so the sum over "
        f"{n} checkpoints is about {n}/2 times the last one's): merge "
        f"~{med(last['merge'], 0) * n / 2 / 60:.0f} min of wall time, route "
        f"~{med(last['route'], 0) * n / 2 / 60:.1f} min, each spent in the learner process "
        "(the recorder runs at the checkpoint, between update bursts).",
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
