"""``ugarl bench``: run the benchmarks under ``bench/`` and collect ``docs/benchmarks.md``.

Each benchmark is a standalone script that writes its own section
(``docs/benchmarks_<name>.md``); this command runs the chosen ones one after
the other (never in parallel: they would steal each other's cores) and joins
every section that exists into ``docs/benchmarks.md``.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
#: name -> what it measures; the order of docs/benchmarks.md.
BENCHMARKS: dict[str, str] = {
    "train": "whole runs of the learning core, the simulator floor, learning targets",
    "critics": "per-call training and inference cost of every critic",
    "floor": "the arithmetic floor of a DDPG update: its products counted, at the CPU's best rate",
    "actor": "each BNN as the actor network: one action, one update (paper Table I)",
    "fig2": "the paper's Fig. 2 (GP and five BNNs on make_moons) on one core",
    "reporting": "overhead of streaming a run to the API",
    "recording": "whole-run cost of the Rerun recording",
    "recording_growth": "one checkpoint's recording step as a long run's recording grows",
    "api": "latency of compare and metrics endpoints",
    "ui": "in-browser render and redraw times",
    "ray": "Ray executor vs the local process pool: sweep wall time, dispatch overhead",
}
HEADER = """# Benchmarks

Produced by `ugarl bench` (or each `bench/bench_<name>.py` alone); every section states the
command and the machine it ran on. The machine has 2 cores and no GPU; variants are
interleaved in one run and medians are quoted because the machine is noisy.
"""


def collect(docs: Path = ROOT / "docs") -> Path:
    parts = [HEADER]
    for name in BENCHMARKS:
        section = docs / f"benchmarks_{name}.md"
        if section.exists():
            parts.append(section.read_text().strip() + "\n")
    out = docs / "benchmarks.md"
    out.write_text("\n".join(parts))
    return out


def run_bench(args: argparse.Namespace) -> int:
    names = list(BENCHMARKS) if args.only is None else args.only.split(",")
    unknown = [n for n in names if n not in BENCHMARKS]
    if unknown:
        print(f"--only: unknown benchmark(s) {unknown}; choose from {list(BENCHMARKS)}")
        return 2
    failed = []
    for name in names:
        script = ROOT / "bench" / f"bench_{name}.py"
        if not script.exists():
            print(f"skipping {name}: {script} does not exist")
            continue
        print(f"== {name}: {BENCHMARKS[name]}", flush=True)
        if subprocess.run([sys.executable, str(script)], cwd=ROOT).returncode != 0:
            failed.append(name)
    out = collect()
    print(f"wrote {out}")
    if failed:
        print(f"failed: {', '.join(failed)}")
        return 1
    return 0


def add_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "bench", help="run the benchmarks", description=__doc__.splitlines()[0]
    )
    p.add_argument("--only", default=None, help=f"comma list of {', '.join(BENCHMARKS)}")
    p.set_defaults(func=run_bench)
    return p
