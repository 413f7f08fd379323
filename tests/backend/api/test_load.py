"""Many light reads at once never lock the server up (issue 21, item 1).

200 GETs of the run list, one run and the sweep list are released at once on a real server
with its default pools (more than its 40 route threads plus 50 read connections: the old
yield-dependency session deadlocked there until the 60 s pool timeout), while a worker's
heartbeat and claim and ``/api/health`` are called again and again. Each is a liveness
bound, not a speed target (those live in ``bench/bench_load.py``): every request is answered,
with 200 or 503 + ``Retry-After``, the probes keep being answered, and the server serves
normally right after.
"""

from __future__ import annotations

import asyncio
import json
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import pytest

from tests.support.records import create_runs
from tests.support.server import LiveServer

CLIENTS = 200
#: Far beyond what any answer here takes when nothing is locked up (well under a second).
ANSWER_S = 20.0
PROBE_S = 5.0


async def call(
    port: int, path: str, timeout: float, body: dict[str, Any] | None = None, **headers: str
) -> tuple[int | str, bool, float]:
    """(status or "timeout", whether Retry-After was sent, seconds) on a fresh connection."""
    t0 = time.monotonic()
    writer = None
    try:
        async with asyncio.timeout(timeout):
            reader, writer = await asyncio.open_connection("127.0.0.1", port)
            method = "GET" if body is None else "POST"
            head = f"{method} {path} HTTP/1.1\r\nHost: 127.0.0.1:{port}\r\nConnection: close\r\n"
            head += "".join(f"{k.replace('_', '-')}: {v}\r\n" for k, v in headers.items())
            data = b"" if body is None else json.dumps(body).encode()
            if body is not None:
                head += f"Content-Type: application/json\r\nContent-Length: {len(data)}\r\n"
            writer.write(head.encode() + b"\r\n" + data)
            first = await reader.readuntil(b"\r\n\r\n")
            while await reader.read(65536):
                pass
        status = int(first.split(b" ", 2)[1])
        return status, b"\nretry-after:" in first.lower(), time.monotonic() - t0
    except TimeoutError:
        return "timeout", False, time.monotonic() - t0
    finally:
        if writer is not None:
            writer.close()


@pytest.mark.slow
def test_two_hundred_concurrent_reads_are_all_answered_and_workers_stay_served(
    start_server: Callable[..., LiveServer],
) -> None:
    server = start_server()  # stopped at teardown, also when the test fails
    port = server.port
    with server.client() as api:
        runs = create_runs(api, 60)
        claimed = api.post("/worker/claim", json={"worker": "load:1"}).json()
        held, lease = claimed["run"]["id"], claimed["lease"]
    # Distinct queries: every one is read from the database (none is a cached answer).
    paths = [f"/api/runs?limit=5&offset={k}" for k in range(CLIENTS // 2)]
    paths += [f"/api/runs/{runs[k % len(runs)]['id']}" for k in range(CLIENTS // 4)]
    paths += ["/api/sweeps"] * (CLIENTS - len(paths))
    beat = {"worker": "load:1", "env_steps": 1, "episodes": 1}

    async def main() -> tuple[list[Any], list[tuple[str, Any]]]:
        probes: list[tuple[str, Any]] = []
        burst = asyncio.gather(*(call(port, p, ANSWER_S) for p in paths))
        while not burst.done():
            probes.append(("health", await call(port, "/api/health", PROBE_S)))
            probes.append(
                (
                    "heartbeat",
                    await call(
                        port, f"/api/worker/runs/{held}/heartbeat", PROBE_S, beat,
                        X_Ugarl_Lease=lease,
                    ),
                )
            )  # fmt: skip
            claim = {"worker": "load:2", "run_id": held}  # held, not queued: 204
            probes.append(("claim", await call(port, "/api/worker/claim", PROBE_S, claim)))
            await asyncio.sleep(0.05)
        return await burst, probes

    # On a thread of its own: where Playwright's sync API runs (the browser tests' session
    # fixture, in the same test process), the main thread already has a running event loop.
    with ThreadPoolExecutor(1) as apart:
        answers, probes = apart.submit(asyncio.run, main()).result()
    unanswered = [(p, a) for p, a in zip(paths, answers, strict=True) if a[0] == "timeout"]
    assert not unanswered, f"{len(unanswered)} of {CLIENTS} got no answer in {ANSWER_S} s"
    bad = [
        (p, a) for p, a in zip(paths, answers, strict=True) if a[0] != 200 and a[:2] != (503, True)
    ]
    assert not bad, bad[:5]
    assert sum(a[0] == 200 for a in answers) >= CLIENTS // 2  # a bound, not a refusal of all
    expected = {"health": {200}, "heartbeat": {200}, "claim": {204}}
    wrong = [(kind, a) for kind, a in probes if a[0] not in expected[kind]]
    assert not wrong, wrong[:5]
    with server.client() as api:
        assert api.get("/runs", params={"limit": 5}, timeout=5).status_code == 200
