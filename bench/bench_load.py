"""Many concurrent clients and one expensive study request against a real server (issue 21).

For each source tree given (``--tree PATH``, e.g. a ``git worktree add /tmp/old REV`` of the
code before; default this checkout), each scenario starts a fresh ``ugarl serve --workers 0``
with the server's default settings on a temporary SQLite file on 127.0.0.1, fills it through
the API with 300 queued runs and one finished run (``--episodes`` episodes, one evaluation
per 10, 20 grids) plus one run a "worker" holds, and then:

1. ``burst``: 30 SSE streams of ``/api/events`` stay open; ``--waves`` times, 200 clients are
   released at once (all 200 requests in flight together), each with one GET of what the
   dashboard polls: the run list, the sweep list, one run, the finished run's grid index
   (light reads) or its last 100 episodes' metrics (a heavy read); a client gives up after 30 s.
2. ``thousand``: the same 30 streams; 1,000 clients released at once mixing the run list,
   the run's metrics, its grid index, its full grids and its CSV; a client gives up after 10 s.
3. ``study``: ``GET /api/studies/paper?seeds=0:N`` for each ``--study-seeds`` N, on a
   database without study runs: status, seconds, and the server's RSS before, at its peak
   (sampled every 50 ms) and 2 s after.

Throughout 1-2 three probes run one after the other, each every 0.2 s: ``/api/health``, the
holder's heartbeat and a worker claim (``run_id`` of a run that is not queued: a 204); each
has a 10 s timeout. After the load, one more run-list GET shows whether the server serves
normally. Every client is a raw HTTP/1.1 connection (``Connection: close``) reading the whole
response; latency is from connect to the last byte; the server's CPU time comes from
``/proc/PID/stat``.

    nice -n 10 .venv/bin/python bench/bench_load.py --tree /tmp/old --tree . --write
"""

from __future__ import annotations

import argparse
import asyncio
import json
import multiprocessing
import statistics
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from bench_api import episode, evaluation  # noqa: E402  (bench/bench_api.py)
from bench_readers import Serve, cpu_seconds, rss_mib  # noqa: E402  (bench/bench_readers.py)
from common import load, machine  # noqa: E402  (bench/common.py)

from worker.contract.grids import encode_grid_values  # noqa: E402

MARK = "<!-- bench_load -->"
STREAMS = 30
LIGHT = ("runs", "sweeps", "run", "grids")


@dataclass
class Result:
    kind: str
    status: int | str  # an HTTP status, "timeout" or "error"
    seconds: float
    retry_after: bool = False
    nbytes: int = 0


async def fetch(
    port: int,
    kind: str,
    path: str,
    timeout: float,
    method: str = "GET",
    body: dict[str, Any] | None = None,
    headers: dict[str, str] | None = None,
) -> Result:
    """One request on its own connection, read to the end (only its size is kept)."""
    t0 = time.perf_counter()
    writer = None
    try:
        async with asyncio.timeout(timeout):
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n"
            for k, v in (headers or {}).items():
                head += f"{k}: {v}\r\n"
            data = b""
            if body is not None:
                data = json.dumps(body).encode()
                head += f"Content-Type: application/json\r\nContent-Length: {len(data)}\r\n"
            writer.write(head.encode() + b"\r\n" + data)
            first = await reader.readuntil(b"\r\n\r\n")
            status = int(first.split(b" ", 2)[1])
            n = 0
            while chunk := await reader.read(65536):
                n += len(chunk)
        return Result(kind, status, time.perf_counter() - t0, b"\nretry-after:" in first.lower(), n)
    except TimeoutError:
        return Result(kind, "timeout", time.perf_counter() - t0)
    except (OSError, asyncio.IncompleteReadError, ValueError, IndexError):
        return Result(kind, "error", time.perf_counter() - t0)
    finally:
        if writer is not None:
            writer.close()


class Site:
    """A seeded server: the finished run, a held run and its lease."""

    def __init__(self, src: Path, tmp: Path, episodes: int, queued: int) -> None:
        self.server = Serve(src, tmp)
        self.port = int(self.server.url.rsplit(":", 1)[1])
        with httpx.Client(base_url=self.server.url + "/api", timeout=300) as api:
            self.finished = self._finished_run(api, episodes)
            api.post("/runs", json={"config": {"task": "reach_2d"}}).raise_for_status()
            claimed = api.post("/worker/claim", json={"worker": "bench-load:2"}).json()
            self.held = int(claimed["run"]["id"])
            self.lease = claimed["lease"]
            body = {"config": {"task": "reach_2d", "critic": "ensemble"}}
            for lo in range(0, queued, 100):
                seeds = list(range(lo, min(lo + 100, queued)))
                api.post("/runs", json={**body, "seeds": seeds}).raise_for_status()
        self.episodes = episodes
        time.sleep(3)  # the event broadcaster sends the seeding's changes before timing starts

    @staticmethod
    def _finished_run(api: httpx.Client, episodes: int) -> int:
        api.post("/runs", json={"config": {"task": "reach_2d"}}).raise_for_status()
        claimed = api.post("/worker/claim", json={"worker": "bench-load:1"}).json()
        rid = int(claimed["run"]["id"])
        lease = {"X-Ugarl-Lease": claimed["lease"]}
        rng = np.random.default_rng(0)
        grid = {"extent": [1.0, 1.5, 0.5, 1.0], "shape": [32, 32]}
        grids = [
            {"episode": e, **grid, "values_b64": encode_grid_values(rng.random((32, 32)))}
            for e in range(0, episodes, max(1, episodes // 20))
        ]
        for lo in range(0, episodes, 2000):
            hi = min(lo + 2000, episodes)
            body = {
                "worker": "bench-load:1",
                "episodes": [episode(e, rng) for e in range(lo, hi)],
                "evaluations": [evaluation(k, rng) for k in range(lo // 10, hi // 10)],
                "grids": [g for g in grids if lo <= g["episode"] < hi],
            }
            api.post(f"/worker/runs/{rid}/results", json=body, headers=lease).raise_for_status()
        fin = {"worker": "bench-load:1", "status": "succeeded"}
        api.post(f"/worker/runs/{rid}/finish", json=fin, headers=lease).raise_for_status()
        return rid

    def paths(self) -> dict[str, str]:
        r = self.finished
        return {
            "runs": "/api/runs?limit=50",
            "sweeps": "/api/sweeps",
            "run": f"/api/runs/{r}",
            "grids": f"/api/runs/{r}/grids",
            "metrics": f"/api/runs/{r}/metrics",
            "metrics since": f"/api/runs/{r}/metrics?since={self.episodes - 100}",
            "full grids": f"/api/runs/{r}/grids?full=1",
            "csv": f"/api/runs/{r}/metrics.csv",
        }


async def probes(
    port: int, held: int, lease: str, finished: int, stop: Any, out: list[Result]
) -> None:
    """/api/health, a heartbeat and a claim, one after the other, every 0.2 s."""
    beat = {"worker": "bench-load:2", "env_steps": 1, "episodes": 1}
    claim = {"worker": "bench-load:3", "run_id": finished}
    headers = {"X-Ugarl-Lease": lease}
    while not stop.is_set():
        out.append(await fetch(port, "health", "/api/health", 10))
        out.append(
            await fetch(
                port, "heartbeat", f"/api/worker/runs/{held}/heartbeat", 10, "POST", beat, headers
            )
        )  # fmt: skip
        out.append(await fetch(port, "claim", "/api/worker/claim", 10, "POST", claim))
        await asyncio.sleep(0.2)


def probe_process(port: int, held: int, lease: str, finished: int, stop: Any, conn: Any) -> None:
    """The probes in a process of their own, so that what they measure is the server: in the
    load generator's event loop they would also wait for its 1,000 clients."""
    out: list[Result] = []
    asyncio.run(probes(port, held, lease, finished, stop, out))
    conn.send(out)


async def sse(port: int, stop: asyncio.Event) -> None:
    """One open event stream, read until the load stops."""
    try:
        reader, writer = await asyncio.open_connection("127.0.0.1", port)
    except OSError:
        return
    writer.write(f"GET /api/events HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\n\r\n".encode())
    try:
        while not stop.is_set():
            try:
                async with asyncio.timeout(0.5):
                    if not await reader.read(65536):
                        return
            except TimeoutError:
                continue
    except OSError:
        pass
    finally:
        writer.close()


async def loaded(site: Site, waves: list[list[str]], timeout: float) -> dict[str, Any]:
    """The streams and probes, then each wave of clients released at once."""
    paths = site.paths()
    stop = asyncio.Event()
    streams = [asyncio.create_task(sse(site.port, stop)) for _ in range(STREAMS)]
    ctx = multiprocessing.get_context("spawn")
    probe_stop = ctx.Event()
    receive, send = ctx.Pipe(duplex=False)
    probe = ctx.Process(
        target=probe_process,
        args=(site.port, site.held, site.lease, site.finished, probe_stop, send),
    )
    await asyncio.sleep(1.0)
    probe.start()
    await asyncio.sleep(2.0)  # the probe process starts (imports) before the load does
    results: list[Result] = []
    cpu0, t0 = cpu_seconds(site.server.proc.pid), time.perf_counter()
    for kinds in waves:
        results += await asyncio.gather(*(fetch(site.port, k, paths[k], timeout) for k in kinds))
    wall = time.perf_counter() - t0
    cpu = cpu_seconds(site.server.proc.pid) - cpu0
    await asyncio.sleep(1.0)
    stop.set()
    probe_stop.set()
    probed: list[Result] = await asyncio.to_thread(receive.recv)
    probe.join(30)
    await asyncio.gather(*streams)
    after = await fetch(site.port, "runs", paths["runs"], 30)
    return {"results": results, "probes": probed, "after": after, "wall": wall, "cpu": cpu}


async def light_cpu(site: Site, n: int) -> float:
    """Server CPU milliseconds per light read, ``n`` of them 50 at a time, nothing else."""
    paths = site.paths()
    sem = asyncio.Semaphore(50)

    async def one(k: int) -> None:
        async with sem:
            kind = LIGHT[k % len(LIGHT)]
            await fetch(site.port, kind, paths[kind], 30)

    cpu0 = cpu_seconds(site.server.proc.pid)
    await asyncio.gather(*(one(k) for k in range(n)))
    return (cpu_seconds(site.server.proc.pid) - cpu0) * 1000 / n


def study(site: Site, seeds: int) -> dict[str, Any]:
    pid = site.server.proc.pid
    time.sleep(1)
    before = peak = rss_mib(pid)
    done = threading.Event()

    def sample() -> None:
        nonlocal peak
        while not done.is_set():
            peak = max(peak, rss_mib(pid))
            time.sleep(0.05)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    t0 = time.perf_counter()
    try:
        resp = httpx.get(f"{site.server.url}/api/studies/paper?seeds=0:{seeds}", timeout=300)
        status: int | str = resp.status_code
    except httpx.TimeoutException:
        status = "timeout"
    seconds = time.perf_counter() - t0
    time.sleep(2)
    done.set()
    sampler.join()
    return {
        "seeds": seeds,
        "status": status,
        "seconds": seconds,
        "before": before,
        "peak": peak,
        "after": rss_mib(pid),
    }


def pct(values: list[float], q: float) -> float:
    s = sorted(values)
    return s[int(q * (len(s) - 1))] if s else float("nan")


def summarise(run: dict[str, Any], timeout: float) -> dict[str, Any]:
    results: list[Result] = run["results"]
    by_kind: dict[str, list[Result]] = {}
    for r in results:
        by_kind.setdefault(r.kind, []).append(r)
    statuses: dict[str, int] = {}
    for r in results:
        statuses[str(r.status)] = statuses.get(str(r.status), 0) + 1
    light = [r.seconds * 1000 for r in results if r.kind in LIGHT and r.status == 200]
    probes: dict[str, list[Result]] = {}
    for r in run["probes"]:
        probes.setdefault(r.kind, []).append(r)
    return {
        "n": len(results),
        "statuses": statuses,
        "unanswered": sum(not isinstance(r.status, int) for r in results),
        "over_timeout": sum(
            (not isinstance(r.status, int)) or r.seconds > timeout for r in results
        ),
        "5xx_without_retry_after": sum(
            isinstance(r.status, int)
            and r.status >= 500
            and not (r.status == 503 and r.retry_after)
            for r in results
        ),
        "light_ok": len(light),
        "light_p50": statistics.median(light) if light else float("nan"),
        "light_p95": pct(light, 0.95),
        "per_kind": {
            k: {
                "ok": sum(r.status == 200 for r in v),
                "n": len(v),
                "p50": statistics.median([r.seconds * 1000 for r in v]),
                "max": max(r.seconds * 1000 for r in v),
            }
            for k, v in by_kind.items()
        },
        "probes": {
            k: {
                "n": len(v),
                "ok": sum(isinstance(r.status, int) and r.status < 300 for r in v),
                "max": max(r.seconds * 1000 for r in v),
            }
            for k, v in probes.items()
        },
        "after": f"{run['after'].status} in {run['after'].seconds * 1000:.0f} ms",
        "cpu": run["cpu"] * 1000 / max(1, len(results)),
        "wall": run["wall"],
    }


def measure(src: Path, args: argparse.Namespace) -> dict[str, Any]:
    out: dict[str, Any] = {}
    mix = ["runs", "sweeps", "run", "grids", "metrics since"]
    burst = [[mix[k % len(mix)] for k in range(200)] for _ in range(args.waves)]
    heavy_mix = ["runs", "metrics", "grids", "full grids", "csv"]
    thousand = [[heavy_mix[k % len(heavy_mix)] for k in range(args.clients)]]
    only = args.only or ["burst", "thousand", "study"]
    for name, waves, timeout in (("burst", burst, 30.0), ("thousand", thousand, 10.0)):
        if name not in only:
            continue
        with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
            site = Site(src, Path(tmp), args.episodes, args.queued)
            try:
                if name == "burst":
                    out["light_cpu_ms"] = asyncio.run(light_cpu(site, 400))
                print(f"  {name} ...", flush=True)
                out[name] = summarise(asyncio.run(loaded(site, waves, timeout)), timeout)
            finally:
                site.server.stop()
    if "study" not in only:
        return out
    with tempfile.TemporaryDirectory(prefix="bench-load-") as tmp:
        site = Site(src, Path(tmp), 100, 0)
        try:
            out["study"] = [study(site, n) for n in args.study_seeds]
        finally:
            site.server.stop()
    return out


def report(results: dict[str, dict[str, Any]], args: argparse.Namespace, command: str) -> str:
    names = list(results)

    def row(label: str, fmt: Any) -> str:
        return f"| {label} | " + " | ".join(fmt(results[n]) for n in names) + " |"

    def statuses(s: dict[str, int]) -> str:
        return ", ".join(f"{k}: {v}" for k, v in sorted(s.items()))

    def probe(sc: str, kind: str) -> Any:
        def fmt(r: dict[str, Any]) -> str:
            p = r[sc]["probes"].get(kind)
            return "none ran" if p is None else f"{p['ok']}/{p['n']} ok, max {p['max']:.0f} ms"

        return fmt

    lines = [
        MARK,
        "## Concurrent clients and study requests (issue 21)",
        "",
        f"`{command}` on {datetime.now(UTC):%Y-%m-%d %H:%M} UTC; {machine()}; load average "
        f"{args.load_before} before, {load()} after. Each column is one source tree, run one "
        "after the other in the same invocation (`bench/bench_load.py` says how); server "
        "defaults, SQLite, 127.0.0.1, client and server on the same 2 cores.",
        "",
        f"Each server holds {args.queued} queued runs, one held run and one finished run of "
        f"{args.episodes:,} episodes. *burst*: 30 SSE streams, then {args.waves} waves of 200 "
        "GETs released at once (run list, sweep list, one run, grid index: light; metrics "
        "of the last 100 episodes: heavy), 30 s client timeout. *thousand*: 30 SSE streams, "
        f"{args.clients} clients at once mixing run list, metrics, grid index, full grids "
        "and CSV, 10 s client timeout. "
        "Probes (health, heartbeat, claim) run every 0.2 s throughout, each with a 10 s timeout.",
        "",
        "| | " + " | ".join(names) + " |",
        "|---|" + "---|" * len(names),
    ]
    first = next(iter(results.values()))
    if "light_cpu_ms" in first:
        lines.append(
            row(
                "server CPU per light read (400, 50 in flight)",
                lambda r: f"{r['light_cpu_ms']:.2f} ms",
            )
        )
    for sc in ("burst", "thousand"):
        if sc not in first:
            continue
        lines += [
            row(f"*{sc}*: statuses", lambda r, sc=sc: statuses(r[sc]["statuses"])),
            row(
                f"*{sc}*: unanswered / over the timeout",
                lambda r, sc=sc: f"{r[sc]['unanswered']} / {r[sc]['over_timeout']}",
            ),
            row(
                f"*{sc}*: 5xx other than 503 + Retry-After",
                lambda r, sc=sc: str(r[sc]["5xx_without_retry_after"]),
            ),
            row(
                f"**{sc}: light reads p50 / p95** (200s)",
                lambda r, sc=sc: (
                    f"**{r[sc]['light_p50']:.0f} / {r[sc]['light_p95']:.0f} ms** "
                    f"({r[sc]['light_ok']})"
                ),
            ),
        ]
        kinds = list(next(iter(results.values()))[sc]["per_kind"])
        for k in kinds:
            lines.append(
                row(
                    f"*{sc}*: `{k}` 200s, p50, max",
                    lambda r, sc=sc, k=k: "{ok}/{n}, {p50:.0f} ms, {max:.0f} ms".format(
                        **r[sc]["per_kind"][k]
                    ),
                )
            )
        for kind in ("health", "heartbeat", "claim"):
            lines.append(row(f"*{sc}*: {kind} probes (target max < 1 s)", probe(sc, kind)))
        lines += [
            row(f"*{sc}*: server CPU per request", lambda r, sc=sc: f"{r[sc]['cpu']:.1f} ms"),
            row(f"*{sc}*: next run-list GET after the load", lambda r, sc=sc: r[sc]["after"]),
        ]
    for i, n in enumerate(args.study_seeds if "study" in first else []):
        lines.append(
            row(
                f"`GET /api/studies/paper?seeds=0:{n}`: status, seconds, RSS before / peak / after",
                lambda r, i=i: (
                    "{status}, {seconds:.1f} s, {before:.0f} / {peak:.0f} / "
                    "{after:.0f} MiB (+{added:.0f})".format(
                        **r["study"][i], added=r["study"][i]["peak"] - r["study"][i]["before"]
                    )
                ),
            )
        )
    lines.append(MARK)
    return "\n".join(lines) + "\n"


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tree", action="append", type=Path, help="source tree (repeatable)")
    p.add_argument("--episodes", type=int, default=2000)
    p.add_argument("--queued", type=int, default=300)
    p.add_argument("--waves", type=int, default=3)
    p.add_argument("--clients", type=int, default=1000)
    p.add_argument("--study-seeds", type=int, nargs="*", default=[1000, 20000])
    p.add_argument(
        "--client-loop",
        choices=("uvloop", "asyncio"),
        default="uvloop",
        help="the load generator's event loop (uvloop: less of its own delay in the latencies)",
    )
    p.add_argument(
        "--only", choices=("burst", "thousand", "study"), action="append", help="scenarios"
    )
    p.add_argument("--write", action="store_true", help="update docs/benchmarks_api.md")
    args = p.parse_args()
    if args.client_loop == "uvloop":
        import uvloop

        asyncio.set_event_loop_policy(uvloop.EventLoopPolicy())
    args.load_before = load()
    command = "bench/bench_load.py " + " ".join(sys.argv[1:])
    trees = args.tree or [ROOT]
    results: dict[str, dict[str, Any]] = {}
    for tree in trees:
        tree = tree.resolve()
        rev = _rev(tree)
        print(f"measuring {tree} ({rev}) ...", flush=True)
        results[f"`{rev}`" + (" (this checkout)" if tree == ROOT else "")] = measure(tree, args)
    text = report(results, args, command.strip())
    print(text)
    if args.write:
        doc = ROOT / "docs" / "benchmarks_api.md"
        old = doc.read_text()
        if MARK in old:
            head, _, rest = old.partition(MARK)
            _, _, tail = rest.partition(MARK)
            new = head + text.rstrip("\n") + tail
        else:
            new = old.rstrip("\n") + "\n\n" + text
        doc.write_text(new)
    return 0


def _rev(tree: Path) -> str:
    import subprocess

    out = subprocess.run(
        ["git", "-C", str(tree), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
    )
    dirty = subprocess.run(
        ["git", "-C", str(tree), "status", "--porcelain", "--", "backend"],
        capture_output=True,
        text=True,
    ).stdout.strip()
    return out.stdout.strip() + ("+changes" if dirty else "")


if __name__ == "__main__":
    raise SystemExit(main())
