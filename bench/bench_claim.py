"""What a claim costs with and without the worker's config vocabulary (``worker.contract.compat``).

On a migrated SQLite file, ``leases.claim`` is timed inside its write transaction as the claim
route runs it, the variants alternating claim by claim so that drift hits them alike:
- ``plain``: no vocabulary (the pick of the oldest queued id);
- ``vocabulary``: this code's vocabulary, the oldest run readable (one config read);
- ``behind N``: an older worker's vocabulary (no ``learner_masks``) with N queued runs it cannot
  read ahead of the first it can; N = ``MAX_READABLE_SCAN`` is the cap's worst case (204).
Each claim is rolled back, so every variant claims from the same queue. Prints a markdown table
of medians and 90th percentiles (ms) with the machine and load average.

Usage: ``python bench/bench_claim.py [--claims 200] [--behind 100 2000] [--out FILE]``.
"""

from __future__ import annotations

import argparse
import logging
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import load, machine  # noqa: E402  (bench/common.py)

from backend.db import Database  # noqa: E402
from backend.settings import Settings  # noqa: E402
from backend.storage import leases, runs  # noqa: E402
from worker.contract.compat import Vocabulary, vocabulary  # noqa: E402
from worker.contract.config import TrainConfig  # noqa: E402
from worker.contract.naming import run_name  # noqa: E402


def _queue(db: Database, n: int, **fields: object) -> None:
    items = []
    for seed in range(n):
        cfg = TrainConfig(**{"steps": 1000, "seed": seed, **fields}).model_dump(mode="json")
        items.append((cfg, run_name(cfg)))
    with db.write() as s:
        runs.create_runs(s, items, ["bench"], "bench")


def _claim_ms(db: Database, settings: Settings, vocab: Vocabulary | None) -> float:
    with db.write() as s:
        t0 = time.perf_counter()
        leases.claim(s, "bench:1", settings, vocabulary=vocab)
        ms = (time.perf_counter() - t0) * 1000
        s.rollback()
    return ms


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--claims", type=int, default=200)
    ap.add_argument("--behind", type=int, nargs="+", default=[100, leases.MAX_READABLE_SCAN + 100])
    ap.add_argument("--out", type=Path)
    args = ap.parse_args()
    logging.getLogger("ugarl.backend").setLevel(logging.ERROR)  # the cap's warning, per claim
    older = vocabulary()
    del older["learner_masks"]
    rows = []
    for behind in [0, *args.behind]:
        with tempfile.TemporaryDirectory() as tmp:
            url = f"sqlite:///{tmp}/bench.db"
            db = Database.open(url)
            db.migrate()
            settings = Settings(database_url=url, data_dir=Path(tmp) / "data", token=None)
            _queue(db, behind, critic="mc_dropout", learner_masks="row")
            _queue(db, 300)
            variants: dict[str, Vocabulary | None]
            if behind == 0:
                variants = {"plain": None, "vocabulary": vocabulary()}
            else:
                variants = {f"behind {behind}": older}
            times: dict[str, list[float]] = {k: [] for k in variants}
            for _ in range(args.claims):
                for name, vocab in variants.items():
                    times[name].append(_claim_ms(db, settings, vocab))
            db.dispose()
        for name, ts in times.items():
            q = statistics.quantiles(ts, n=10)
            rows.append(f"| {name} | {statistics.median(ts):.2f} | {q[-1]:.2f} | {len(ts)} |")
    text = "\n".join(
        [
            f"Machine: {machine()}; load average before: {load()}.",
            f"Command: `python bench/bench_claim.py --claims {args.claims} --behind "
            f"{' '.join(map(str, args.behind))}`.",
            "",
            "| claim | median ms | p90 ms | claims |",
            "| --- | ---: | ---: | ---: |",
            *rows,
            "",
            f"Load average after: {load()}.",
        ]
    )
    print(text)
    if args.out:
        args.out.write_text(text + "\n")


if __name__ == "__main__":
    main()
