"""``GET /api/events`` delivers run changes (status, progress) and deletions live."""

from __future__ import annotations

import contextlib
import json
import queue
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import pytest

from tests.support.records import TINY
from tests.support.server import LiveServer


@pytest.fixture(scope="module")
def server(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    s = LiveServer(tmp_path_factory.mktemp("events"))
    s.start()
    yield s
    s.stop()


class Stream:
    """Reads an SSE stream in a thread; parsed events land in ``events``."""

    def __init__(self, url: str, headers: dict[str, str] | None = None) -> None:
        self.events: queue.Queue[dict[str, Any]] = queue.Queue()
        self.connected = threading.Event()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._read, args=(url, headers or {}), daemon=True)
        self._thread.start()
        assert self.connected.wait(20), "no SSE connection"

    def _read(self, url: str, headers: dict[str, str]) -> None:
        with contextlib.suppress(httpx.HTTPError):  # the server went away at teardown
            self._consume(url, headers)

    def _consume(self, url: str, headers: dict[str, str]) -> None:
        with httpx.stream(
            "GET", url, headers=headers, timeout=httpx.Timeout(30, read=None)
        ) as resp:
            assert resp.headers["content-type"].startswith("text/event-stream")
            ev: dict[str, Any] = {}
            for line in resp.iter_lines():
                if self._stop.is_set():
                    return
                if line.startswith(":"):
                    self.connected.set()  # the server's first line is a comment
                elif line == "":
                    if "data" in ev:
                        self.events.put(ev)
                    ev = {}
                else:
                    field, _, value = line.partition(":")
                    ev[field] = value.removeprefix(" ")

    def wait_for(self, pred: Any, timeout: float = 15.0) -> dict[str, Any]:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            try:
                ev = self.events.get(timeout=0.5)
            except queue.Empty:
                continue
            data = json.loads(ev["data"])
            if pred(ev.get("event"), data):
                return {**ev, "data": data}
        pytest.fail("expected event did not arrive")

    def close(self) -> None:
        self._stop.set()


@pytest.mark.slow
def test_status_and_progress_changes_are_pushed(server: LiveServer) -> None:
    stream = Stream(server.url + "/api/events")
    try:
        with server.client() as api:
            (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
            rid = run["id"]
            ev = stream.wait_for(
                lambda e, d: e == "run" and d["id"] == rid and d["status"] == "queued"
            )
            assert ev["data"]["name"] == run["name"] and int(ev["id"]) > 0

            assert api.post("/worker/claim", json={"worker": "w"}).json()["run"]["id"] == rid
            stream.wait_for(lambda e, d: e == "run" and d["id"] == rid and d["status"] == "running")

            api.post(
                f"/worker/runs/{rid}/heartbeat",
                json={"worker": "w", "env_steps": 250, "episodes": 5},
            )
            ev = stream.wait_for(
                lambda e, d: e == "run" and d["id"] == rid and d["env_steps"] == 250
            )
            assert ev["data"]["episodes"] == 5

            api.post(f"/worker/runs/{rid}/finish", json={"worker": "w", "status": "succeeded"})
            stream.wait_for(
                lambda e, d: e == "run" and d["id"] == rid and d["status"] == "succeeded"
            )

            assert api.delete(f"/runs/{rid}").status_code == 204
            stream.wait_for(lambda e, d: e == "run_deleted" and d == {"id": rid})
    finally:
        stream.close()


@pytest.mark.slow
def test_reconnect_with_last_event_id_catches_up(server: LiveServer) -> None:
    with server.client() as api:
        (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
        first = Stream(server.url + "/api/events")
        api.post(f"/runs/{run['id']}/cancel")
        ev = first.wait_for(lambda e, d: d.get("id") == run["id"] and d["status"] == "cancelled")
        first.close()
        # Changes while disconnected are replayed from the id the browser last saw.
        api.post(f"/runs/{run['id']}/retry")
        second = Stream(server.url + "/api/events", headers={"Last-Event-ID": ev["id"]})
        try:
            replay = second.wait_for(
                lambda e, d: d.get("id") == run["id"] and d["status"] == "queued", 5
            )
            assert int(replay["id"]) > int(ev["id"])
        finally:
            second.close()


@pytest.mark.slow
def test_open_streams_do_not_hold_the_shutdown(tmp_path_factory: pytest.TempPathFactory) -> None:
    server = LiveServer(tmp_path_factory.mktemp("events-stop"))
    server.start()
    streams = [Stream(server.url + "/api/events") for _ in range(3)]
    code = server.stop()
    for s in streams:
        s.close()
    assert code == 0
    # The server closed the streams itself: uvicorn's graceful-shutdown timeout never fired.
    assert "timeout graceful shutdown exceeded" not in server.log()
