"""API latency check: compare (20 runs x 1000 points) and metrics (10,000 episodes).

Starts a real ``ugarl serve --workers 0`` on a temporary SQLite file, uploads
synthetic rows through the worker endpoints (records shaped like
``worker.core.reporting``'s), then times requests over HTTP on 127.0.0.1 with httpx
(wall clock from request to the last body byte) and reports medians. Writes
docs/benchmarks_api.md.

    .venv/bin/python bench/bench_api.py              # writes docs/benchmarks_api.md
    .venv/bin/python bench/bench_api.py --repeats 50 --no-write
"""

from __future__ import annotations

import argparse
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent

from common import machine  # noqa: E402  (bench/common.py)

WORKER = "bench:1"
BUDGETS_MS = {"compare": 200.0, "metrics": 100.0}


def episode(e: int, rng: np.random.Generator, steps: int = 50) -> dict[str, Any]:
    """A realistic episode record (all keys of the schema)."""
    return {
        "episode": e,
        "env_steps": steps * (e + 1),
        "success": float(rng.random() < min(0.95, e / 800)),
        "return": float(-50 + 45 * min(1, e / 800) + rng.normal()),
        "collisions": 0,
        "initial_pos": rng.random(3).round(4).tolist(),
        "goal": rng.random(3).round(4).tolist(),
        "score_mean": float(rng.random()),
        "score_std": float(rng.random()),
        "score_min": 0.0,
        "score_max": float(rng.random() + 1),
        "score_chosen": float(rng.random() + 1),
        "critic_loss": float(rng.random()),
        "actor_loss": float(-rng.random()),
        "q_mean": float(-5 * rng.random()),
        "sigma_mean": float(rng.random() / 4),
        "dropout_rates": None,
        "wall_time": e * 0.31,
    }


def evaluation(k: int, rng: np.random.Generator, steps: int = 50) -> dict[str, Any]:
    return {
        "epoch": k,
        "episode": k + 1,
        "env_steps": steps * (k + 1),
        "test_success": float(min(1.0, k / 700 + 0.1 * rng.random())),
        "safe_success": None,
        "test_return": float(-20 + rng.random()),
    }


class Serve:
    def __init__(self, tmp: Path) -> None:
        env = {
            **os.environ,
            "PYTHONPATH": str(ROOT),
            "DATABASE_URL": f"sqlite:///{tmp / 'bench.db'}",
            "UGARL_DATA_DIR": str(tmp / "ck"),
            "UGARL_TOKEN": "",
        }
        self.log = tmp / "server.log"
        with self.log.open("wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "worker.cli.main", "serve", "--port", "0", "--workers", "0"],
                cwd=ROOT, env=env, stdout=f, stderr=subprocess.STDOUT,
            )  # fmt: skip
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            if m := re.search(r"serving on (http://\S+)", self.log.read_text()):
                self.url = m.group(1)
                try:
                    httpx.get(self.url + "/api/health").raise_for_status()
                    return
                except httpx.HTTPError:
                    pass
            time.sleep(0.2)
        raise RuntimeError(self.log.read_text())

    def stop(self) -> None:
        self.proc.terminate()
        self.proc.wait(30)


def seed(
    api: httpx.Client, runs: int, episodes: int, evals: int, dropouts: list[float]
) -> list[int]:
    """Queue, claim and fill ``runs`` runs through the worker endpoints."""
    ids = []
    per = runs // len(dropouts)
    for d in dropouts:
        body = {
            "config": {"task": "reach_2d", "critic": "mc_dropout", "dropout": d},
            "seeds": list(range(per)),
        }
        resp = api.post("/runs", json=body)
        resp.raise_for_status()
        for _ in resp.json()["runs"]:
            claimed = api.post("/worker/claim", json={"worker": WORKER}).json()
            rid = claimed["run"]["id"]
            lease = {"X-Ugarl-Lease": claimed["lease"]}
            rng = np.random.default_rng(rid)
            for lo in range(0, max(episodes, evals), 1000):
                batch = {
                    "worker": WORKER,
                    "episodes": [episode(e, rng) for e in range(lo, min(lo + 1000, episodes))],
                    "evaluations": [evaluation(k, rng) for k in range(lo, min(lo + 1000, evals))],
                }
                api.post(
                    f"/worker/runs/{rid}/results", json=batch, headers=lease
                ).raise_for_status()
            done = {"worker": WORKER, "status": "succeeded"}
            api.post(f"/worker/runs/{rid}/finish", json=done, headers=lease)
            ids.append(rid)
    return ids


def timeit(api: httpx.Client, path: str, params: dict[str, Any], repeats: int) -> dict[str, float]:
    api.get(path, params=params).raise_for_status()  # warm-up (query plans, page cache)
    times, size = [], 0
    for _ in range(repeats):
        t0 = time.perf_counter()
        resp = api.get(path, params=params)
        size = len(resp.content)
        times.append((time.perf_counter() - t0) * 1000)
        resp.raise_for_status()
    times.sort()
    return {
        "median": statistics.median(times),
        "p90": times[int(0.9 * (len(times) - 1))],
        "min": times[0],
        "bytes": size,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    where = machine()
    with tempfile.TemporaryDirectory() as tmp:
        server = Serve(Path(tmp))
        try:
            with httpx.Client(base_url=server.url + "/api", timeout=120) as api:
                t0 = time.perf_counter()
                twenty = seed(api, 20, 1000, 1000, [0.05, 0.1, 0.2, 0.5])
                (big,) = seed(api, 1, 10_000, 1000, [0.1])
                seeding = time.perf_counter() - t0
                ids = ",".join(map(str, twenty))
                rows: list[tuple[str, str, dict[str, float]]] = [
                    (
                        "compare",
                        "compare, 20 runs x 1000 episodes, `metric=success`, 4 groups x 5 seeds",
                        timeit(api, "/compare", {"runs": ids, "metric": "success"}, args.repeats),
                    ),
                    (
                        "compare",
                        "compare, same, `smooth=50`",
                        timeit(
                            api,
                            "/compare",
                            {"runs": ids, "metric": "success", "smooth": 50},
                            args.repeats,
                        ),
                    ),
                    (
                        "compare",
                        "compare, same 20 runs as one group (`group_by=`): CI over 20 seeds",
                        timeit(
                            api,
                            "/compare",
                            {"runs": ids, "metric": "success", "group_by": ""},
                            args.repeats,
                        ),
                    ),
                    (
                        "compare",
                        "compare, 20 runs x 1000 evaluations, `metric=test_success`",
                        timeit(
                            api, "/compare", {"runs": ids, "metric": "test_success"}, args.repeats
                        ),
                    ),
                    (
                        "compare",
                        "compare, 20 runs, `metric=score_chosen` (read from the stored JSON)",
                        timeit(
                            api, "/compare", {"runs": ids, "metric": "score_chosen"}, args.repeats
                        ),
                    ),
                    (
                        "metrics",
                        "metrics, 10,000 episodes + 1000 evaluations, `since=0`",
                        timeit(api, f"/runs/{big}/metrics", {"since": 0}, args.repeats),
                    ),
                    (
                        "",
                        "metrics, incremental poll `since=9990`",
                        timeit(api, f"/runs/{big}/metrics", {"since": 9990}, args.repeats),
                    ),
                    ("", "run list, 50 runs", timeit(api, "/runs", {"limit": 50}, args.repeats)),
                ]
        finally:
            server.stop()

    lines = [
        "# API benchmarks",
        "",
        "Measured by `bench/bench_api.py`: a real `ugarl serve --workers 0` on a temporary SQLite",
        "file, rows uploaded through the worker endpoints, requests timed over HTTP on 127.0.0.1",
        f"with httpx (request sent -> last body byte), median of {args.repeats} after one warm-up.",
        "",
        f"Machine: {where}.",
        "",
        "| request | median | p90 | min | response | budget |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for kind, label, r in rows:
        budget = f"< {BUDGETS_MS[kind]:.0f} ms" if kind in BUDGETS_MS else ""
        lines.append(
            f"| {label} | {r['median']:.1f} ms | {r['p90']:.1f} ms | {r['min']:.1f} ms "
            f"| {r['bytes'] / 1024:.0f} KiB | {budget} |"
        )
    lines += [
        "",
        "The machine is shared: the load average above is the other engineers' training and",
        "tests. The medians include that contention; `min` is closer to an idle machine.",
        "`score_*` and `wall_time` are read with `json_extract` from the stored rows, so they",
        "miss the covering index of the real columns (`success`, `return`, `critic_loss`,",
        "`actor_loss`, `q_mean`, `sigma_mean`, `collisions` and the evaluation metrics).",
        "",
        "Seeding 21 runs (30,000 episode rows, 21,000 evaluation rows) through the API took "
        f"{seeding:.1f} s.",
        "",
        f"Generated {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; rerun with "
        "`.venv/bin/python bench/bench_api.py`.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        (ROOT / "docs" / "benchmarks_api.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
