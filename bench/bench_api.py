"""API latency on both stores: compare (20 runs x 1000 points) and metrics (10,000 episodes).

Starts two real ``ugarl serve --workers 0``, one on a temporary SQLite file and one
on a throwaway PostgreSQL 15 cluster (``tests/support/postgres.py``: Debian's server,
``fsync=off``), uploads the same synthetic rows to both through the worker endpoints
(records shaped like ``worker.core.reporting``'s), then times each request over HTTP
on 127.0.0.1 with httpx (wall clock from request to the last body byte), alternating
the two servers request by request so machine drift hits both alike, and reports
medians and their ratio. Writes docs/benchmarks_api.md.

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
sys.path.insert(0, str(ROOT))

from common import load, machine  # noqa: E402  (bench/common.py)

from tests.support.postgres import PostgresCluster  # noqa: E402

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
    def __init__(self, tmp: Path, database_url: str) -> None:
        tmp.mkdir(parents=True, exist_ok=True)
        env = {
            **os.environ,
            "PYTHONPATH": str(ROOT),
            "DATABASE_URL": database_url,
            "UGARL_DATA_DIR": str(tmp / "ck"),
            "UGARL_TOKEN": "",
        }
        self.log = tmp / "server.log"
        with self.log.open("wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "ugarl.main", "serve", "--port", "0", "--workers", "0"],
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


STORES = ("sqlite", "postgresql")


def comparable(value: Any) -> Any:
    """``value`` without the keys that differ between two seedings (times, revisions)."""
    if isinstance(value, dict):
        return {k: comparable(v) for k, v in value.items() if not k.endswith("_at") and k != "rev"}
    if isinstance(value, list):
        return [comparable(v) for v in value]
    return value


def timeit(
    apis: dict[str, httpx.Client], path: str, params: dict[str, Any], repeats: int
) -> dict[str, dict[str, float]]:
    """Per store: median, p90, min (ms) and response size; the stores alternate per repeat."""
    bodies = {}
    for name, api in apis.items():  # warm-up (query plans, page cache)
        resp = api.get(path, params=params)
        resp.raise_for_status()
        bodies[name] = comparable(resp.json())
    if bodies["sqlite"] != bodies["postgresql"]:
        raise AssertionError(f"{path}: the two stores answer differently")
    times: dict[str, list[float]] = {name: [] for name in apis}
    size = {name: 0 for name in apis}
    for i in range(repeats):
        order = list(apis) if i % 2 == 0 else list(reversed(apis))
        for name in order:
            t0 = time.perf_counter()
            resp = apis[name].get(path, params=params)
            size[name] = len(resp.content)
            times[name].append((time.perf_counter() - t0) * 1000)
            resp.raise_for_status()
    out = {}
    for name, ts in times.items():
        ts.sort()
        out[name] = {
            "median": statistics.median(ts),
            "p90": ts[int(0.9 * (len(ts) - 1))],
            "min": ts[0],
            "bytes": size[name],
        }
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=30)
    parser.add_argument("--no-write", action="store_true", help="print only")
    args = parser.parse_args()
    where = f"{machine()}, PostgreSQL 15; load average {load()} at the start"
    started = datetime.now(UTC)
    cluster = PostgresCluster().start()
    servers: dict[str, Serve] = {}
    seeding: dict[str, float] = {}
    try:
        with tempfile.TemporaryDirectory() as tmp:
            urls = {
                "sqlite": f"sqlite:///{Path(tmp) / 'sqlite' / 'bench.db'}",
                "postgresql": cluster.create_database("bench"),
            }
            for name in STORES:
                servers[name] = Serve(Path(tmp) / name, urls[name])
            apis = {
                name: httpx.Client(base_url=servers[name].url + "/api", timeout=120)
                for name in STORES
            }
            ids: dict[str, tuple[str, int]] = {}
            for name, api in apis.items():
                t0 = time.perf_counter()
                twenty = seed(api, 20, 1000, 1000, [0.05, 0.1, 0.2, 0.5])
                (big,) = seed(api, 1, 10_000, 1000, [0.1])
                seeding[name] = time.perf_counter() - t0
                ids[name] = (",".join(map(str, twenty)), big)
            assert ids["sqlite"] == ids["postgresql"], ids
            runs, big = ids["sqlite"]
            cases: list[tuple[str, str, str, dict[str, Any]]] = [
                (
                    "compare",
                    "compare, 20 runs x 1000 episodes, `metric=success`, 4 groups x 5 seeds",
                    "/compare",
                    {"runs": runs, "metric": "success"},
                ),
                (
                    "compare",
                    "compare, same, `smooth=50`",
                    "/compare",
                    {"runs": runs, "metric": "success", "smooth": 50},
                ),
                (
                    "compare",
                    "compare, same 20 runs as one group (`group_by=`): CI over 20 seeds",
                    "/compare",
                    {"runs": runs, "metric": "success", "group_by": ""},
                ),
                (
                    "compare",
                    "compare, 20 runs x 1000 evaluations, `metric=test_success`",
                    "/compare",
                    {"runs": runs, "metric": "test_success"},
                ),
                (
                    "compare",
                    "compare, 20 runs, `metric=score_chosen` (read from the stored JSON)",
                    "/compare",
                    {"runs": runs, "metric": "score_chosen"},
                ),
                (
                    "metrics",
                    "metrics, 10,000 episodes + 1000 evaluations, `since=0`",
                    f"/runs/{big}/metrics",
                    {"since": 0},
                ),
                (
                    "",
                    "metrics, incremental poll `since=9990`",
                    f"/runs/{big}/metrics",
                    {"since": 9990},
                ),
                ("", "run list, 50 runs", "/runs", {"limit": 50}),
                ("", "run list, tag filter", "/runs", {"limit": 50, "tag": "none"}),
            ]
            rows = [
                (kind, label, timeit(apis, path, params, args.repeats))
                for kind, label, path, params in cases
            ]
            for api in apis.values():
                api.close()
    finally:
        for server in servers.values():
            server.stop()
        cluster.stop()

    lines = [
        "# API benchmarks: SQLite and PostgreSQL side by side",
        "",
        "Measured by `bench/bench_api.py`: two real `ugarl serve --workers 0`, one on a temporary",
        "SQLite file and one on a throwaway PostgreSQL 15 cluster (Debian's server, `fsync=off`,",
        "127.0.0.1), the same rows uploaded to both through the worker endpoints, requests timed",
        "over HTTP on 127.0.0.1 with httpx (request sent -> last body byte), the two servers",
        f"alternating request by request; median of {args.repeats} after one warm-up each. Both",
        "servers' answers are checked equal before timing.",
        "",
        f"Command: `.venv/bin/python bench/bench_api.py`. Date: {started:%Y-%m-%d %H:%M} UTC.",
        f"Machine: {where}.",
        "",
        "| request | SQLite median | PostgreSQL median | PG / SQLite | SQLite p90 | PG p90 "
        "| response | budget |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for kind, label, r in rows:
        budget = f"< {BUDGETS_MS[kind]:.0f} ms" if kind in BUDGETS_MS else ""
        a, b = r["sqlite"], r["postgresql"]
        lines.append(
            f"| {label} | {a['median']:.1f} ms | {b['median']:.1f} ms "
            f"| {b['median'] / a['median']:.2f} | {a['p90']:.1f} ms | {b['p90']:.1f} ms "
            f"| {a['bytes'] / 1024:.0f} KiB | {budget} |"
        )
    lines += [
        "",
        "The machine is shared (the load average above is other work: training, test suites,",
        "a study server), so absolute figures are noisy; the two stores were timed interleaved,",
        "so their ratio is the figure to read. The PostgreSQL server runs on the same 2 cores",
        "as the API process and the client. `score_*` and `wall_time` are read from the stored",
        "JSON text (`json_extract` on SQLite, `::jsonb ->> key` on PostgreSQL), so they miss the",
        "covering index of the real columns.",
        "",
        "Seeding 21 runs (30,000 episode rows, 21,000 evaluation rows) through the API took "
        f"{seeding['sqlite']:.1f} s on SQLite and {seeding['postgresql']:.1f} s on PostgreSQL.",
        "",
    ]
    text = "\n".join(lines)
    print(text)
    if not args.no_write:
        (ROOT / "docs" / "benchmarks_api.md").write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
