"""Whole-run wall and CPU time of two source trees side by side: did a change slow training?

Runs ``train()`` on ``reach`` for every critic in ``--critics``, alternating the two
trees run by run (A B, then B A on the next repetition) so that machine drift hits
both alike, each run in a fresh process with only that tree on ``PYTHONPATH``. Times
are those of ``train()`` alone (imports excluded): wall time, and CPU time of the run's
processes (the learner and its collector child), which a shared, overloaded machine
disturbs far less than wall time. Prints a markdown table of medians and the ratios
new / base after every repetition (``--out`` keeps the latest).

Usage: ``python bench/bench_trees.py --base /tmp/base [--new .] [--reps 3] [--steps 10000]
[--critics nn,mc_dropout,ensemble]``; make the base tree with ``git worktree add /tmp/base <sha>``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import load, machine  # noqa: E402  (bench/common.py)

# Runs inside the tree under test; knows both the old flat layout and worker/core.
RUN = """
import json, resource, sys, tempfile, time
from pathlib import Path
import worker
assert Path(worker.__file__).resolve().is_relative_to(Path(sys.argv[2]).resolve()), worker.__file__
try:
    from worker.contract.config import TrainConfig
    from worker.core.reporting import NullReporter
    from worker.core.train import train
except ImportError:
    from worker.config import TrainConfig
    from worker.reporting import NullReporter
    from worker.train import train
cfg = TrainConfig(**json.loads(sys.argv[1]))
with tempfile.TemporaryDirectory() as tmp:
    def cpu():
        r = [resource.getrusage(w) for w in (resource.RUSAGE_SELF, resource.RUSAGE_CHILDREN)]
        return sum(x.ru_utime + x.ru_stime for x in r)
    c, t = cpu(), time.perf_counter()
    result = train(cfg, Path(tmp), NullReporter())
    wall, used = time.perf_counter() - t, cpu() - c
    print(json.dumps({"wall": wall, "cpu": used, "success": result.final_test_success}))
"""


def run(tree: Path, cfg: dict) -> tuple[float, float]:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    out = subprocess.run(
        [sys.executable, "-c", RUN, json.dumps(cfg), str(tree)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        check=False,
    )
    if out.returncode != 0:
        raise RuntimeError(f"run in {tree} failed:\n{out.stderr[-3000:]}")
    got = json.loads(out.stdout.strip().splitlines()[-1])
    return float(got["wall"]), float(got["cpu"])


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--base", type=Path, required=True, help="the reference source tree")
    p.add_argument("--new", type=Path, default=ROOT, help="the tree under test (default: this one)")
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--steps", type=int, default=10_000)
    p.add_argument("--critics", default="nn,mc_dropout,ensemble")
    p.add_argument("--out", type=Path, default=None, help="also write the table here")
    args = p.parse_args(argv)
    trees = {"base": args.base.resolve(), "new": args.new.resolve()}
    critics = args.critics.split(",")
    times: dict[tuple[str, str], list[tuple[float, float]]] = {
        (c, t): [] for c in critics for t in trees
    }
    load_before = load()
    for rep in range(args.reps):
        order = ["base", "new"] if rep % 2 == 0 else ["new", "base"]
        for critic in critics:
            cfg = {"task": "reach", "critic": critic, "steps": args.steps, "seed": rep}
            for name in order:
                wall, cpu = run(trees[name], cfg)
                times[critic, name].append((wall, cpu))
                print(
                    f"  {critic} {name} rep {rep}: {wall:.1f} s wall, {cpu:.1f} s CPU",
                    file=sys.stderr,
                    flush=True,
                )
        text = table(args, critics, times, load_before, rep + 1)
        print(text, flush=True)
        if args.out is not None:
            args.out.write_text(text + "\n")
    return 0


def table(
    args: argparse.Namespace,
    critics: list[str],
    times: dict[tuple[str, str], list[tuple[float, float]]],
    load_before: str,
    reps_done: int,
) -> str:
    rows = [
        f"Command: `python bench/bench_trees.py --base {args.base} --reps {args.reps} "
        f"--steps {args.steps} --critics {args.critics}` ({reps_done} of {args.reps} "
        "repetitions done)  ",
        f"Machine: {machine()}  ",
        f"Date: {time.strftime('%Y-%m-%d %H:%M')}  ",
        f"Load averages (1, 5, 15 min): {load_before} before, {load()} now",
        "",
        "| critic | wall base (s) | wall new (s) | new / base | CPU base (s) | CPU new (s) "
        "| new / base | runs base (wall/CPU s) | runs new (wall/CPU s) |",
        "| --- | ---: | ---: | ---: | ---: | ---: | ---: | --- | --- |",
    ]
    for critic in critics:
        b, n = times[critic, "base"], times[critic, "new"]
        wb, wn = (statistics.median(x[0] for x in v) for v in (b, n))
        cb, cn = (statistics.median(x[1] for x in v) for v in (b, n))

        def runs(v: list[tuple[float, float]]) -> str:
            return ", ".join(f"{w:.0f}/{c:.0f}" for w, c in v)

        rows.append(
            f"| {critic} | {wb:.1f} | {wn:.1f} | {wn / wb:.2f}x | {cb:.1f} | {cn:.1f} | "
            f"{cn / cb:.2f}x | {runs(b)} | {runs(n)} |"
        )
    return "\n".join(rows)


if __name__ == "__main__":
    raise SystemExit(main())
