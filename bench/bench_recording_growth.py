"""What one checkpoint's recording step costs as a long run's recording grows.

At each checkpoint the recorder appends the closed segment to ``recording.rrd``.
Until 2026-12-21 its stream cut a chunk on Rerun's 200 ms timer (about two rows per
chunk in a run, which logs a few rows a second) and it combined the files with
``rerun rrd merge``, which decodes every message of the recording. Now chunks are cut
at checkpoints (or 2 MiB) and the files are combined with ``rerun rrd route``, which
copies messages without decoding them.

Two real :class:`Recorder` streams are fed the same content, what a Push run at its
defaults logs per checkpoint interval (``record=evaluations``: the training episodes'
scalars, five evaluations of ten episodes with gripper and object paths): one with the
old chunking (two rows per chunk, as measured on a study run's segment with ``rerun rrd
stats``: 1.97), one with :data:`BATCHER`. At marks along the run, each pipeline's step is
timed on its own files, alternating: before = old chunks + merge, now = new chunks +
route (and route on the old chunks, to part the two effects). CPU is the ``rerun``
child's user + system time; wall is the call's.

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
from datetime import datetime, timedelta
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("RERUN_ANALYTICS", "0")

import rerun as rr  # noqa: E402
from common import load, machine  # noqa: E402  (bench/common.py)

from worker.contract.config import TrainConfig  # noqa: E402
from worker.core import recording  # noqa: E402
from worker.core.collector import EvalTrace  # noqa: E402
from worker.core.recording import Recorder, _rrd  # noqa: E402
from worker.core.replay import Episode  # noqa: E402

#: The chunks a run's stream cut on Rerun's default 200 ms timer.
OLD_CHUNKS = rr.ChunkBatcherConfig(flush_tick=timedelta(days=1), flush_num_rows=2)
STEPS = {"before": "merge", "route only": "route", "now": "route"}


def log_interval(recs: list[Recorder], cfg: TrainConfig, first: int, seed: int) -> None:
    """What a Push run records between two checkpoints (episodes ``first`` onwards)."""
    T = 50
    for rec in recs:
        rng = np.random.default_rng(seed)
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
            if (i + 1) % cfg.eval_every:
                continue
            epoch = (i + 1) // cfg.eval_every - 1
            rec.evaluation({"episode": i, "env_steps": T * (i + 1), "test_success": 0.5})
            for k in range(cfg.eval_episodes):
                pos = rng.random((T + 1, 6))
                trace = EvalTrace(epoch, k, i, T * (i + 1), pos, np.zeros(T, bool), np.zeros(3))
                rec.evaluation_episode(trace)


def child_cpu(call: Callable[[], object]) -> tuple[float, float]:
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
    rows = []
    real_append = recording.append
    with tempfile.TemporaryDirectory() as tmp:
        saved: dict[Path, tuple[Path, Path]] = {}

        def keep(segment: Path, dest: Path) -> None:
            """The recorder's own append, keeping its inputs at a mark."""
            kept = tuple(Path(tmp) / f"{dest.parent.name}-{n}.rrd" for n in ("base", "segment"))
            shutil.copyfile(dest, kept[0])
            shutil.copyfile(segment, kept[1])
            saved[dest.parent] = (kept[0], kept[1])
            real_append(segment, dest)

        old = Recorder(cfg, Path(tmp) / "old", "growth", batcher=OLD_CHUNKS)
        new = Recorder(cfg, Path(tmp) / "new", "growth")
        for c in range(1, args.checkpoints + 1):
            log_interval([old, new], cfg, (c - 1) * cfg.checkpoint_every, seed=c)
            recording.append = keep if c in marks else real_append  # type: ignore[assignment]
            for rec in (old, new):
                rec.checkpoint(c * cfg.checkpoint_every)
            if c not in marks:
                continue
            files = {"before": saved[old.path.parent], "route only": saved[old.path.parent]}
            files["now"] = saved[new.path.parent]
            got: dict[str, list[tuple[float, float]]] = {k: [] for k in STEPS}
            for _ in range(args.reps):
                for name, how in STEPS.items():
                    base, segment = files[name]
                    dest = Path(tmp) / "out.rrd"
                    argv = (how, str(base), str(segment), "-o", str(dest))
                    got[name].append(child_cpu(lambda a=argv: _rrd(*a)))
                    dest.unlink()
            sizes = {k: files[k][0].stat().st_size for k in ("before", "now")}
            rows.append((c, sizes, got))
            print(c, {k: f"{v / 1e6:.1f} MB" for k, v in sizes.items()},
                  {k: [f"{w:.2f}/{u:.2f}" for w, u in v] for k, v in got.items()})  # fmt: skip
        recording.append = real_append
        old.close()
        new.close()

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
        "steps), written by two real `Recorder` streams from the same content. At each mark, "
        "the recording before the checkpoint and that interval's segment are combined: "
        "*before* = chunks of two rows (Rerun's 200 ms timer in a run) + `rrd merge`; "
        "*route only* = the same files + `rrd route`; *now* = chunks cut at checkpoints + "
        f"`rrd route`. Alternating, {args.reps} reps; medians, wall / CPU in seconds.",
        "",
        "| checkpoint | steps | recording before / now (MB) | before | route only | now "
        "| wall before / now |",
        "| ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for c, sizes, got in rows:
        cells = " | ".join(f"{med(got[k], 0):.2f} / {med(got[k], 1):.2f}" for k in STEPS)
        ratio = med(got["before"], 0) / med(got["now"], 0)
        lines.append(
            f"| {c} | {c * cfg.checkpoint_every * 50:,} | {sizes['before'] / 1e6:.1f} / "
            f"{sizes['now'] / 1e6:.1f} | {cells} | {ratio:.0f}x |"
        )
    # Each step grows linearly with the recording: over a run the sum is about n/2 times the last.
    c, _, last = rows[-1]
    total = {k: med(last[k], 0) * c / 2 / 60 for k in STEPS}
    lines += [
        "",
        f"Over the whole run (each step grows linearly with the recording, so the sum over {c} "
        f"checkpoints is about {c}/2 times the last one's), wall time in the learner process, "
        "which the step blocks: " + ", ".join(f"{k} ~{v:.1f} min" for k, v in total.items()) + ".",
    ]
    args.out.write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
