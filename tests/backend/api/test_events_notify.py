"""PostgreSQL's LISTEN/NOTIFY wakes the SSE feed: a change arrives long before the next poll."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

from tests.backend.api.test_events import Stream
from tests.support.postgres import PostgresCluster
from tests.support.records import TINY
from tests.support.server import LiveServer

pytestmark = pytest.mark.single_store  # PostgreSQL only: SQLite has no notifications


def test_a_change_is_pushed_without_waiting_for_the_poll(
    tmp_path: Path, postgres_cluster: PostgresCluster
) -> None:
    server = LiveServer(
        tmp_path / "pg",
        database_url=postgres_cluster.create_database("notify"),
        env={"UGARL_EVENTS_POLL_SECONDS": "30"},  # the poll alone would take up to 30 s
    ).start()
    stream = Stream(server.url + "/api/events")
    try:
        time.sleep(1.5)  # the listener is connected (it connects once at start)
        with server.client() as api:
            t0 = time.monotonic()
            (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
            stream.wait_for(lambda e, d: e == "run" and d["id"] == run["id"], timeout=10)
            first = time.monotonic() - t0
            t0 = time.monotonic()
            assert api.post(f"/runs/{run['id']}/cancel").status_code == 200
            stream.wait_for(lambda e, d: e == "run" and d["status"] == "cancelled", timeout=10)
            second = time.monotonic() - t0
        assert first < 5 and second < 5, (first, second)
    finally:
        stream.close()
        server.stop()
