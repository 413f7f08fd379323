"""Memory and latency of the API under many or slow readers (issue 11, item 3).

For each source tree given (this checkout, and ``--baseline REV`` extracted
with ``git archive`` for a side-by-side run), starts a real
``ugarl serve --workers 0`` on a temporary SQLite file, uploads one run of
``--episodes`` episodes through the worker endpoints, then measures:

1. *stalled readers*: ``--stalled`` clients each send ``GET /api/runs/{id}/metrics``,
   read 1 KB and stop reading. The server's resident memory (``VmRSS`` of its
   process, sampled every 0.1 s) is read before, at its peak while they hold
   their connections for ``--hold`` seconds, and 3 s after they left;
2. *streams + GETs*: ``--streams`` SSE streams of ``/api/events`` stay open while a
   worker uploads a result batch every 0.5 s (so every stream gets events) and
   ``--gets`` GETs of what the dashboard polls run ``--concurrency`` at a time:
   the run list, one run, the incremental metrics of the big run
   (``since`` = its last 100 episodes) and the run's grid index. Latency is wall
   clock from request to last body byte; p50/p95 over all GETs.

    .venv/bin/python bench/bench_readers.py                       # this checkout only
    .venv/bin/python bench/bench_readers.py --baseline 7d20a3c --write
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import os
import re
import socket
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent

from bench_api import episode, evaluation  # noqa: E402  (bench/bench_api.py)
from common import load, machine  # noqa: E402  (bench/common.py)

WORKER = "bench-readers:1"
MiB = 1024 * 1024
TARGETS = {"added_mib": 150.0, "p50_ms": 100.0, "p95_ms": 500.0}
MARK = "<!-- bench_readers -->"


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of the process so far."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


class Serve:
    """``ugarl serve --workers 0`` from the source tree ``src`` on a fresh database."""

    def __init__(self, src: Path, tmp: Path) -> None:
        module = next(
            (
                m
                for m in ("ugarl.main", "worker.cli.main")
                if (src / f"{m.replace('.', '/')}.py").exists()
            ),
            "backend.cli",
        )  # the entry point's module in this tree, or in the older trees compared
        env = {
            **os.environ,
            "PYTHONPATH": str(src),
            "DATABASE_URL": f"sqlite:///{tmp / 'bench.db'}",
            "UGARL_DATA_DIR": str(tmp / "ck"),
            "UGARL_TOKEN": "",
        }
        self.log = tmp / "server.log"
        with self.log.open("wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", module, "serve", "--port", "0", "--workers", "0"],
                cwd=src, env=env, stdout=f, stderr=subprocess.STDOUT,
            )  # fmt: skip
        deadline = time.monotonic() + 90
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
        try:
            self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait(10)


class Worker:
    """A claimed run and the calls a worker makes on it (with its lease, if it has one)."""

    def __init__(self, api: httpx.Client) -> None:
        api.post(
            "/runs", json={"config": {"task": "reach_2d", "steps": 5_000_000}}
        ).raise_for_status()
        claimed = api.post("/worker/claim", json={"worker": WORKER}).json()
        self.api = api
        self.rid = int(claimed["run"]["id"])
        lease = claimed.get("lease")
        self.headers = {"X-Ugarl-Lease": lease} if lease else {}

    def results(self, episodes: list[dict[str, Any]], evaluations: list[dict[str, Any]]) -> None:
        body = {"worker": WORKER, "episodes": episodes, "evaluations": evaluations}
        self.api.post(
            f"/worker/runs/{self.rid}/results", json=body, headers=self.headers
        ).raise_for_status()


def fill(worker: Worker, episodes: int) -> None:
    rng = np.random.default_rng(0)
    for lo in range(0, episodes, 5000):
        hi = min(lo + 5000, episodes)
        evals = [evaluation(k, rng) for k in range(lo // 10, hi // 10)]
        worker.results([episode(e, rng) for e in range(lo, hi)], evals)


def stalled_readers(server: Serve, rid: int, n: int, hold: float) -> dict[str, Any]:
    url = httpx.URL(server.url)
    pid = server.proc.pid
    time.sleep(2)
    before = rss_mib(pid)
    peak = before
    socks: list[socket.socket] = []
    statuses: dict[str, int] = {}
    stop = threading.Event()

    def sample() -> None:
        nonlocal peak
        while not stop.is_set():
            peak = max(peak, rss_mib(pid))
            time.sleep(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    request = f"GET /api/runs/{rid}/metrics HTTP/1.1\r\nHost: {url.host}:{url.port}\r\n\r\n"
    for _ in range(n):
        s = socket.create_connection((url.host, url.port))
        s.sendall(request.encode())
        socks.append(s)
    for s in socks:  # each reads its first 1 KB (a 503 is the whole answer)
        s.settimeout(60)
        try:
            head = s.recv(1024)
            code = head.split(b" ", 2)[1].decode() if head.startswith(b"HTTP/") else "none"
        except (TimeoutError, OSError):
            code = "timeout"
        statuses[code] = statuses.get(code, 0) + 1
    time.sleep(hold)
    held_rss = rss_mib(pid)
    for s in socks:
        s.close()
    time.sleep(3)
    stop.set()
    sampler.join()
    after = rss_mib(pid)
    return {
        "before_mib": before,
        "peak_mib": peak,
        "held_mib": held_rss,
        "after_mib": after,
        "added_mib": peak - before,
        "statuses": statuses,
    }


async def streams_and_gets(
    server: Serve, worker: Worker, episodes: int, streams: int, gets: int, concurrency: int
) -> dict[str, Any]:
    base = server.url + "/api"
    rid = worker.rid
    received = [0] * streams
    stop = asyncio.Event()

    async def stream(i: int, client: httpx.AsyncClient) -> None:
        with contextlib.suppress(httpx.HTTPError, asyncio.CancelledError):
            async with client.stream("GET", base + "/events") as resp:
                async for line in resp.aiter_lines():
                    if line.startswith("data:"):
                        received[i] += 1
                    if stop.is_set():
                        return

    async def writer() -> None:
        rng = np.random.default_rng(1)
        e = episodes
        while not stop.is_set():
            await asyncio.to_thread(worker.results, [episode(e, rng)], [])
            e += 1
            await asyncio.sleep(0.5)

    paths = [
        ("/runs", {"limit": 50}),
        (f"/runs/{rid}", {}),
        (f"/runs/{rid}/metrics", {"since": episodes - 100}),
        (f"/runs/{rid}/grids", {}),
    ]
    latencies: dict[str, list[float]] = {p: [] for p, _ in paths}
    failures = 0
    limits = httpx.Limits(max_connections=streams + concurrency + 4)
    timeout = httpx.Timeout(120, read=None)
    async with httpx.AsyncClient(limits=limits, timeout=timeout) as client:
        tasks = [asyncio.create_task(stream(i, client)) for i in range(streams)]
        write = asyncio.create_task(writer())
        await asyncio.sleep(2)
        sem = asyncio.Semaphore(concurrency)
        cpu0 = cpu_seconds(server.proc.pid)

        async def get(k: int) -> None:
            nonlocal failures
            path, params = paths[k % len(paths)]
            async with sem:
                t0 = time.perf_counter()
                resp = await client.get(base + path, params=params)
                await resp.aread()
                latencies[path].append((time.perf_counter() - t0) * 1000)
                failures += resp.status_code != 200

        await asyncio.gather(*(get(k) for k in range(gets)))
        cpu_ms = (cpu_seconds(server.proc.pid) - cpu0) * 1000 / gets
        stop.set()
        write.cancel()
        for t in tasks:
            t.cancel()
        await asyncio.gather(*tasks, write, return_exceptions=True)
    flat = sorted(x for v in latencies.values() for x in v)
    return {
        "p50_ms": statistics.median(flat),
        "p95_ms": flat[int(0.95 * (len(flat) - 1))],
        "max_ms": flat[-1],
        "per_path_p50_ms": {p: statistics.median(v) for p, v in latencies.items()},
        "failures": failures,
        "events_per_stream": statistics.median(received) if received else 0,
        "server_cpu_ms_per_get": cpu_ms,
    }


def measure(src: Path, args: argparse.Namespace) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="bench-readers-") as tmp:
        server = Serve(src, Path(tmp))
        try:
            with httpx.Client(base_url=server.url + "/api", timeout=300) as api:
                worker = Worker(api)
                t0 = time.perf_counter()
                fill(worker, args.episodes)
                fill_s = time.perf_counter() - t0
                size = len(api.get(f"/runs/{worker.rid}/metrics").content)
                stalled = stalled_readers(server, worker.rid, args.stalled, args.hold)
                alone = asyncio.run(
                    streams_and_gets(server, worker, args.episodes, 0, args.gets, args.concurrency)
                )
                mixed = asyncio.run(
                    streams_and_gets(
                        server, worker, args.episodes, args.streams, args.gets, args.concurrency
                    )
                )
        finally:
            server.stop()
    alone = {f"alone_{k}": v for k, v in alone.items()}
    return {"fill_s": fill_s, "metrics_bytes": size, **stalled, **mixed, **alone}


def extract(rev: str, dest: Path) -> Path:
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev], check=True, capture_output=True
    ).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def report(results: dict[str, dict[str, Any]], args: argparse.Namespace, command: str) -> str:
    names = list(results)
    rows = [
        ("metrics response of the run", lambda r: f"{r['metrics_bytes'] / MiB:.1f} MiB"),
        ("server RSS before the stalled readers", lambda r: f"{r['before_mib']:.0f} MiB"),
        ("peak RSS while they stall", lambda r: f"{r['peak_mib']:.0f} MiB"),
        (
            "**added by the stalled readers** (target < 150 MiB)",
            lambda r: f"**{r['added_mib']:.0f} MiB**",
        ),
        ("RSS 3 s after they left", lambda r: f"{r['after_mib']:.0f} MiB"),
        (
            "stalled readers' status lines",
            lambda r: ", ".join(f"{k}: {v}" for k, v in sorted(r["statuses"].items())),
        ),
        ("**GET p50** (target < 100 ms)", lambda r: f"**{r['p50_ms']:.0f} ms**"),
        ("**GET p95** (target < 500 ms)", lambda r: f"**{r['p95_ms']:.0f} ms**"),
        ("GET max", lambda r: f"{r['max_ms']:.0f} ms"),
        ("server CPU per GET (load-independent)", lambda r: f"{r['server_cpu_ms_per_get']:.1f} ms"),
        (
            "same GETs without streams: p50 / p95",
            lambda r: f"{r['alone_p50_ms']:.0f} / {r['alone_p95_ms']:.0f} ms",
        ),
        (
            "same GETs without streams: server CPU per GET",
            lambda r: f"{r['alone_server_cpu_ms_per_get']:.1f} ms",
        ),
        ("failed GETs", lambda r: str(r["failures"])),
        ("events received per stream (median)", lambda r: f"{r['events_per_stream']:.0f}"),
    ]
    paths = list(next(iter(results.values()))["per_path_p50_ms"])
    rows += [(f"p50 `GET {p}`", lambda r, p=p: f"{r['per_path_p50_ms'][p]:.0f} ms") for p in paths]
    lines = [
        MARK,
        "## Many and slow readers (issue 11, item 3)",
        "",
        f"`{command}` on {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; load before "
        f"the run {args.load_before}. The machine was shared with other jobs (a study server "
        "and other sessions' tests), so absolute figures are noisy; both trees ran in the "
        "same invocation, one after the other.",
        "",
        f"One run of {args.episodes:,} episodes; {args.stalled} clients read 1 KB of its "
        f"`GET /api/runs/{{id}}/metrics` and stall for {args.hold:.0f} s; then "
        f"{args.streams} SSE streams stay open (a result batch every 0.5 s) while {args.gets} "
        f"GETs of the dashboard's polls run {args.concurrency} at a time.",
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    for label, fmt in rows:
        lines.append(f"| {label} | " + " | ".join(fmt(results[n]) for n in names) + " |")
    lines += [
        "",
        "Server settings are the defaults (`heavy_reads=4`, `heavy_read_wait_seconds=10`, "
        "`stall_seconds=30`): a stalled reader holds one of 4 heavy-read slots until it is cut "
        "off, the others queue and get 503 with `Retry-After` after 10 s.",
        MARK,
    ]
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--episodes", type=int, default=50_000)
    p.add_argument("--stalled", type=int, default=150)
    p.add_argument("--hold", type=float, default=15.0)
    p.add_argument("--streams", type=int, default=30)
    p.add_argument("--gets", type=int, default=200)
    p.add_argument("--concurrency", type=int, default=20)
    p.add_argument("--baseline", help="a git revision to measure side by side (git archive)")
    p.add_argument("--write", action="store_true", help="update docs/benchmarks.md")
    args = p.parse_args()
    args.load_before = load()
    command = "python bench/bench_readers.py " + " ".join(sys.argv[1:])
    results: dict[str, dict[str, Any]] = {}
    with tempfile.TemporaryDirectory(prefix="bench-readers-src-") as tmp:
        if args.baseline:
            src = extract(args.baseline, Path(tmp))
            print(f"measuring {args.baseline} ...", flush=True)
            results[f"`{args.baseline}` (before)"] = measure(src, args)
        print("measuring this checkout ...", flush=True)
        results["this checkout"] = measure(ROOT, args)
    text = report(results, args, command.strip())
    print(text)
    if args.write:
        doc = ROOT / "docs" / "benchmarks.md"
        old = doc.read_text()
        if MARK in old:
            head, _, rest = old.partition(MARK)
            _, _, tail = rest.partition(MARK)
            new = head + text.rstrip("\n") + tail
        else:
            new = old.rstrip("\n") + "\n\n" + text
        doc.write_text(new)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
