"""The study's ensemble-cost claim, measured: critics interleaved on a quiet machine.

The paper says Deep Ensemble's computational time is "roughly three to four times more than MC
Dropout". The study's own runs cannot say (they ran in blocks by config beside other work), so
the registered claim ``fig4-ensemble-cost`` (studies/paper.toml) reads this benchmark: each rep
trains every critic once, in an order rotated per rep so that a drift of the machine hits all
critics alike, and a rep's critics form a pair (the claim's unit is the rep).

Usage (on a quiet machine; about 15 minutes per rep at push / 50,000 steps on 2 cores)::

    python bench/study_cost.py --task push --steps 50000 --reps 5 \\
        --out docs/reproduction/cost/ensemble-cost.csv

Each finished run appends a row (rep, critic, task, steps, seed, seconds, started_at, load1,
final_test_success, probe_ms_before, probe_ms_after) so an interrupted benchmark keeps what it
measured; ``--resume`` skips the (rep, critic) rows the file already has.

The probe is the machine's state beside each run: one fixed ``nn`` update
(``bench_critics.ddpg_update``), median thread CPU over ``PROBE_CALLS`` calls, timed just
before and just after the run. The host of this VM has changed speed threefold within an hour
(docs/benchmarks_floor.md) while hot matrix products kept their rate, so a wall time alone
cannot tell a slower critic from a slower machine; a rep whose probes differ says the machine
moved under it. The registered claim reads ``seconds`` only; the probes are for the reader.
"""

from __future__ import annotations

import argparse
import csv
import os
import statistics
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench_critics import ddpg_update  # noqa: E402  (bench/bench_critics.py)
from common import machine  # noqa: E402  (bench/common.py)

from worker.contract.config import TrainConfig  # noqa: E402

COLUMNS = (
    "rep",
    "critic",
    "task",
    "steps",
    "seed",
    "seconds",
    "started_at",
    "load1",
    "final_test_success",
    "probe_ms_before",
    "probe_ms_after",
)
CRITICS = ("nn", "mc_dropout", "ensemble")
PROBE_CALLS = 200
PROBE_WARMUP = 20


def probe_ms(calls: int = PROBE_CALLS, warmup: int = PROBE_WARMUP) -> float:
    """Median thread-CPU milliseconds of one fixed ``nn`` update (bfloat16, one torch thread)."""
    import torch

    before = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        update = ddpg_update("nn", "bfloat16")  # as docs/benchmarks_floor.md measured it
        cpu = []
        for i in range(warmup + calls):
            c0 = time.thread_time()
            update()
            if i >= warmup:
                cpu.append(time.thread_time() - c0)
    finally:
        torch.set_num_threads(before)
    return 1000 * statistics.median(cpu)


def order(rep: int, critics: tuple[str, ...]) -> list[str]:
    """The critics of ``rep``, rotated by the rep so that each runs first as often as any."""
    k = rep % len(critics)
    return list(critics[k:] + critics[:k])


def read_rows(path: Path) -> list[dict[str, str]]:
    if not path.is_file():
        return []
    with path.open(newline="", encoding="utf-8") as f:
        return list(csv.DictReader(f))


def upgrade(path: Path, rows: list[dict[str, str]]) -> None:
    """Rewrite a file of an older layout (fewer columns) in ``COLUMNS``, old cells kept, new
    ones empty, so that resumed rows line up with the header."""
    with path.open(newline="", encoding="utf-8") as f:
        header = next(csv.reader(f), [])
    if tuple(header) == COLUMNS:
        return
    unknown = set(header) - set(COLUMNS)
    if unknown:
        raise SystemExit(f"{path}: unknown columns {sorted(unknown)}; not resuming into it")
    tmp = path.with_suffix(path.suffix + ".tmp")
    with tmp.open("w", newline="", encoding="utf-8") as f:
        w = csv.DictWriter(f, COLUMNS, restval="", lineterminator="\n")
        w.writeheader()
        w.writerows(rows)
    tmp.replace(path)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--task", default="push")
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--reps", type=int, default=5)
    p.add_argument("--critics", default=",".join(CRITICS))
    p.add_argument("--out", type=Path, default=ROOT / "docs/reproduction/cost/ensemble-cost.csv")
    p.add_argument("--resume", action="store_true", help="skip (rep, critic) rows already there")
    args = p.parse_args(argv)
    critics = tuple(c.strip() for c in args.critics.split(",") if c.strip())
    from worker.core.reporting import NullReporter
    from worker.core.train import train

    args.out.parent.mkdir(parents=True, exist_ok=True)
    fresh = not args.out.is_file() or not args.resume
    have: set[tuple[int, str]] = set()
    if not fresh:
        rows = read_rows(args.out)
        upgrade(args.out, rows)
        have = {(int(r["rep"]), r["critic"]) for r in rows}
    print(f"machine: {machine()}", flush=True)
    with args.out.open("w" if fresh else "a", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        if fresh:
            w.writerow(COLUMNS)
        for rep in range(args.reps):
            for critic in order(rep, critics):
                if (rep, critic) in have:
                    continue
                cfg = TrainConfig(task=args.task, critic=critic, steps=args.steps, seed=rep)
                probe_before = probe_ms()
                started = datetime.now(UTC).isoformat()
                load1 = os.getloadavg()[0]
                with tempfile.TemporaryDirectory() as tmp:
                    t = time.perf_counter()
                    result = train(cfg, Path(tmp), NullReporter())
                    seconds = time.perf_counter() - t
                probe_after = probe_ms()
                w.writerow(
                    [rep, critic, args.task, args.steps, rep, f"{seconds:.3f}", started,
                     f"{load1:.2f}", result.final_test_success, f"{probe_before:.3f}",
                     f"{probe_after:.3f}"]
                )  # fmt: skip
                f.flush()
                print(
                    f"rep {rep} {critic}: {seconds:.1f} s (load {load1:.2f}; probe "
                    f"{probe_before:.2f} -> {probe_after:.2f} ms)",
                    flush=True,
                )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
