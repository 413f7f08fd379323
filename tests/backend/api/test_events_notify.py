"""PostgreSQL's LISTEN/NOTIFY wakes the SSE feed: a change arrives long before the next poll."""

from __future__ import annotations

from pathlib import Path

import pytest
from sqlalchemy import create_engine, text

from backend.events import CHANNEL
from tests.backend.api.test_events import Stream
from tests.support.postgres import PostgresCluster
from tests.support.records import TINY
from tests.support.server import LiveServer, wait_until

pytestmark = pytest.mark.single_store  # PostgreSQL only: SQLite has no notifications

#: The broadcaster's poll period, the most the settings allow: the server starts, listens and
#: gets both changes well within it, so an event that arrives at all was pushed by a NOTIFY.
POLL_SECONDS = 60
ARRIVES = 10


def listening(database_url: str) -> bool:
    """Whether the server's listener connection has sent its ``LISTEN``."""
    engine = create_engine(database_url)
    try:
        with engine.connect() as conn:
            return bool(
                conn.execute(
                    text(
                        "SELECT count(*) FROM pg_stat_activity"
                        " WHERE datname = current_database() AND query = :listen"
                    ),
                    {"listen": f"LISTEN {CHANNEL}"},
                ).scalar()
            )
    finally:
        engine.dispose()


@pytest.mark.slow
def test_a_change_is_pushed_without_waiting_for_the_poll(
    tmp_path: Path, postgres_cluster: PostgresCluster
) -> None:
    url = postgres_cluster.create_database("notify")
    server = LiveServer(
        tmp_path / "pg", database_url=url, env={"UGARL_EVENTS_POLL_SECONDS": str(POLL_SECONDS)}
    ).start()
    stream = Stream(server.url + "/api/events")
    try:
        wait_until(lambda: listening(url), 30, what="the server's LISTEN connection")
        with server.client() as api:
            (run,) = api.post("/runs", json={"config": TINY}).json()["runs"]
            stream.wait_for(lambda e, d: e == "run" and d["id"] == run["id"], timeout=ARRIVES)
            assert api.post(f"/runs/{run['id']}/cancel").status_code == 200
            stream.wait_for(lambda e, d: e == "run" and d["status"] == "cancelled", timeout=ARRIVES)
    finally:
        stream.close()
        server.stop()
