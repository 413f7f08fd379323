"""Memory and latency stay bounded under many or slow readers (issue 11, item 3).

Large responses are streamed from the database in chunks (never built whole);
heavy reads run a bounded number at a time, queue, then get 503 with
``Retry-After``; a reader that stops reading is cut off after
``UGARL_STALL_SECONDS``; every SSE stream is served from one shared change
feed (its catch-up on reconnect included) instead of querying the database.
The memory and latency targets themselves live in ``bench/bench_readers.py``.
"""

from __future__ import annotations

import json
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
import uvicorn
from sqlalchemy import event

from backend.app import create_app
from backend.settings import Settings
from tests.support.records import TINY, episode_row, eval_row
from tests.support.server import LiveServer as Server


def _drain(api: httpx.Client) -> None:
    for run in api.get("/runs", params={"status": "queued", "limit": 1000}).json()["runs"]:
        api.post(f"/runs/{run['id']}/cancel")


def _filled_run(api: httpx.Client, episodes: int, batch: int = 5000) -> int:
    """A finished run with ``episodes`` episode rows and one evaluation per 100."""
    _drain(api)
    (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
    claimed = api.post("/worker/claim", json={"worker": "filler"}).json()
    assert claimed["run"]["id"] == run["id"]
    for start in range(0, episodes, batch):
        eps = [episode_row(i) for i in range(start, min(start + batch, episodes))]
        evals = [
            eval_row(i // 100, i, 50 * (i + 1), 0.5) for i in range(start, start + len(eps), 100)
        ]
        resp = api.post(
            f"/worker/runs/{run['id']}/results",
            json={"worker": "filler", "episodes": eps, "evaluations": evals},
        )
        assert resp.status_code == 200, resp.text
    api.post(f"/worker/runs/{run['id']}/finish", json={"worker": "filler", "status": "succeeded"})
    return int(run["id"])


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    s = Server(
        tmp_path_factory.mktemp("heavy"),
        env={
            "UGARL_HEAVY_READS": "1",
            "UGARL_HEAVY_READ_WAIT_SECONDS": "0.5",
            "UGARL_STALL_SECONDS": "3",
        },
    )
    s.start()
    yield s
    s.stop()


@pytest.mark.slow
def test_metrics_are_streamed_in_chunks_and_complete(server: Server) -> None:
    with server.client() as api:
        rid = _filled_run(api, 6000)
        with api.stream("GET", f"/runs/{rid}/metrics") as resp:
            assert resp.status_code == 200
            assert resp.headers["content-type"] == "application/json"
            assert "content-length" not in resp.headers  # not built whole
            assert resp.headers["transfer-encoding"] == "chunked"
            body = json.loads(resp.read())
        assert [e["episode"] for e in body["episodes"]] == list(range(6000))
        assert body["episodes"][10] == episode_row(10)
        assert [e["epoch"] for e in body["evaluations"]] == list(range(60))
        tail = api.get(f"/runs/{rid}/metrics", params={"since": 5950}).json()
        assert [e["episode"] for e in tail["episodes"]] == list(range(5950, 6000))
        assert [e["epoch"] for e in tail["evaluations"]] == []
        csv_text = api.get(f"/runs/{rid}/metrics.csv").text
        assert csv_text.count("\n") == 6001
        empty = api.get(f"/runs/{rid}/metrics", params={"since": 10**6}).json()
        assert empty == {"episodes": [], "evaluations": []}
        assert api.get("/runs/999999/metrics").status_code == 404


def _stalled_reader(server: Server, path: str) -> socket.socket:
    """A client that asks for ``path``, reads 1 KB and then stops reading."""
    url = httpx.URL(server.url)
    s = socket.socket()
    s.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
    s.connect((url.host, url.port))
    s.sendall(f"GET {path} HTTP/1.1\r\nHost: {url.host}:{url.port}\r\n\r\n".encode())
    assert s.recv(1024).startswith(b"HTTP/1.1 200")
    return s


@pytest.mark.slow
def test_heavy_reads_queue_then_503_and_stalled_readers_are_cut_off(server: Server) -> None:
    with server.client() as api:
        rid = _filled_run(api, 30_000)
        stalled = _stalled_reader(server, f"/api/runs/{rid}/metrics")
        try:
            t0 = time.monotonic()
            busy = api.get(f"/runs/{rid}/metrics")
            waited = time.monotonic() - t0
            assert busy.status_code == 503, busy.status_code
            assert int(busy.headers["retry-after"]) >= 1
            assert "heavy" in busy.json()["detail"]
            assert waited >= 0.4  # it queued before giving up
            for path in (
                f"/runs/{rid}/metrics.csv",
                f"/runs/{rid}/grids?full=1",
                f"/compare?runs={rid}",
            ):
                assert api.get(path).status_code == 503, path
            # Light reads are not queued behind heavy ones.
            assert api.get(f"/runs/{rid}").status_code == 200
            # The stalled reader is cut off after UGARL_STALL_SECONDS; then reads work again.
            deadline = time.monotonic() + 30
            while api.get(f"/runs/{rid}/metrics", params={"since": 29_990}).status_code == 503:
                assert time.monotonic() < deadline, "the stalled reader kept its slot"
                time.sleep(0.5)
            assert time.monotonic() - t0 >= 2.5
        finally:
            stalled.close()
        # A queued reader gets the slot once the one before it finishes.
        results: list[int] = []

        def read() -> None:
            with server.client() as c:
                results.append(c.get(f"/runs/{rid}/metrics", params={"since": 29_000}).status_code)

        threads = [threading.Thread(target=read) for _ in range(3)]
        for t in threads:
            t.start()
        for t in threads:
            t.join()
        assert 200 in results


# --- one shared change feed for every SSE stream (in-process, to count queries) ---------


class InProcessServer:
    """``create_app`` under uvicorn in a thread, so the test can watch its database engine."""

    def __init__(self, tmp: Path) -> None:
        settings = Settings(
            database_url=f"sqlite:///{tmp / 'feed.db'}",
            data_dir=tmp / "ck",
            events_poll_seconds=0.2,
        )
        self.app = create_app(settings)
        self.server = uvicorn.Server(
            uvicorn.Config(self.app, host="127.0.0.1", port=0, log_level="warning")
        )
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self) -> InProcessServer:
        self.thread.start()
        deadline = time.monotonic() + 30
        while not self.server.started:
            assert time.monotonic() < deadline, "server did not start"
            time.sleep(0.05)
        port = self.server.servers[0].sockets[0].getsockname()[1]
        self.url = f"http://127.0.0.1:{port}"
        return self

    def __exit__(self, *exc: Any) -> None:
        self.app.state.broadcaster.close_streams()
        self.server.should_exit = True
        self.thread.join(30)


def _read_events(url: str, headers: dict[str, str], n: int, out: list[list[int]]) -> None:
    got: list[int] = []
    with httpx.stream("GET", url, headers=headers, timeout=httpx.Timeout(30)) as resp:
        assert resp.status_code == 200
        for line in resp.iter_lines():
            if line.startswith("data:"):
                got.append(json.loads(line[5:])["id"])
                if len(got) == n:
                    break
    out.append(got)


@pytest.mark.slow
def test_sse_streams_share_one_change_feed(tmp_path: Path) -> None:
    with InProcessServer(tmp_path) as srv:
        statements: list[str] = []
        engine = srv.app.state.db.read_engine

        @event.listens_for(engine, "before_cursor_execute")
        def _count(conn: Any, cursor: Any, statement: str, *args: Any) -> None:
            if "FROM runs" in statement:
                statements.append(statement)

        with httpx.Client(base_url=srv.url + "/api", timeout=30) as api:
            first: list[list[int]] = []
            watcher = threading.Thread(
                target=_read_events, args=(srv.url + "/api/events", {}, 5, first)
            )
            watcher.start()
            time.sleep(0.5)
            ids = [
                r["id"]
                for r in api.post("/runs", json={"config": TINY, "seeds": [0]}).json()["runs"]
            ]
            for seed in range(1, 5):
                ids += [
                    r["id"]
                    for r in api.post("/runs", json={"config": {**TINY, "seed": seed}}).json()[
                        "runs"
                    ]
                ]
            watcher.join(30)
            assert first == [ids], first  # every change reached the live stream
        # 30 browsers reconnect, each with the id of the event before the five changes.
        before = len(statements)
        streams: list[list[int]] = []
        readers = [
            threading.Thread(
                target=_read_events,
                args=(srv.url + "/api/events", {"Last-Event-ID": "1"}, 4, streams),
            )
            for _ in range(30)
        ]
        t0 = time.monotonic()
        for r in readers:
            r.start()
        for r in readers:
            r.join(30)
        elapsed = time.monotonic() - t0
        assert streams == [ids[1:]] * 30
        polls = elapsed / 0.2 + 2
        assert len(statements) - before <= polls, (len(statements) - before, polls)
        event.remove(engine, "before_cursor_execute", _count)
