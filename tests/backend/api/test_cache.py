"""Kept answers are never stale (issue 21): every read right after a write sees it.

Light reads and small heavy reads are answered from memory until something they depend on
changes (``backend/api/reads.py``); each step here reads twice (the second is a kept answer),
writes, and reads again at once.
"""

from __future__ import annotations

import time
from pathlib import Path

import anyio
import httpx
import pytest
from fastapi.testclient import TestClient

from backend.api.reads import url_key
from tests.support.app import app_client
from tests.support.asgi import call, http_scope
from tests.support.records import create_runs, episode_row


def _twice(api: httpx.Client, path: str, **params: object) -> httpx.Response:
    first = api.get(path, params=params)
    again = api.get(path, params=params)
    assert (again.status_code, again.content) == (first.status_code, first.content)
    assert again.headers.get("content-type") == first.headers.get("content-type")
    assert again.headers.get("content-disposition") == first.headers.get("content-disposition")
    return again


@pytest.mark.slow
def test_every_read_sees_the_write_before_it(api: httpx.Client) -> None:
    a, b = create_runs(api, 2, tags=["cache"])
    listed = _twice(api, "/runs", tag="cache").json()
    assert listed["total"] == 2
    assert _twice(api, f"/runs/{a['id']}").json()["status"] == "queued"
    claimed = api.post("/worker/claim", json={"worker": "cache:1", "run_id": a["id"]})
    assert claimed.status_code == 200
    assert _twice(api, f"/runs/{a['id']}").json()["status"] == "running"
    assert _twice(api, f"/runs/{a['id']}/metrics").json()["episodes"] == []
    csv_before = _twice(api, f"/runs/{a['id']}/metrics.csv").text
    rows = {"worker": "cache:1", "episodes": [episode_row(e) for e in range(3)]}
    assert api.post(f"/worker/runs/{a['id']}/results", json=rows).status_code == 200
    metrics = _twice(api, f"/runs/{a['id']}/metrics").json()
    assert [r["episode"] for r in metrics["episodes"]] == [0, 1, 2]
    assert _twice(api, f"/runs/{a['id']}/metrics", since=2).json()["episodes"][0]["episode"] == 2
    assert _twice(api, f"/runs/{a['id']}/metrics.csv").text != csv_before
    assert _twice(api, f"/runs/{a['id']}").json()["episodes"] == 3
    # The other run's answers follow its own changes.
    assert api.post(f"/runs/{b['id']}/cancel").status_code == 200
    assert _twice(api, f"/runs/{b['id']}").json()["status"] == "cancelled"
    assert _twice(api, "/runs", tag="cache", status="cancelled").json()["total"] == 1
    assert api.patch(f"/runs/{b['id']}", json={"name": "renamed"}).status_code == 200
    assert _twice(api, f"/runs/{b['id']}").json()["name"] == "renamed"
    assert api.delete(f"/runs/{b['id']}").status_code == 204
    assert _twice(api, f"/runs/{b['id']}").status_code == 404
    assert _twice(api, "/runs", tag="cache").json()["total"] == 1
    fin = {"worker": "cache:1", "status": "succeeded"}
    assert api.post(f"/worker/runs/{a['id']}/finish", json=fin).status_code == 200
    assert _twice(api, f"/runs/{a['id']}").json()["status"] == "succeeded"


@pytest.mark.slow
def test_an_answer_is_kept_before_a_slow_reader_has_it(tmp_path: Path) -> None:
    """A large answer whose first reader stalls is kept at once, so the requests that arrive
    while it is still being sent are not built again (each rebuild of a 2,000-row CSV took a
    heavy-read slot and ~50 ms of the server's CPU under 1,000 clients)."""
    with app_client(tmp_path) as client:
        path = _csv_of_a_run(client)
        app = client.app
        scope = http_scope("GET", path)

        async def stalled_reader() -> bool:
            body_reached, release = anyio.Event(), anyio.Event()

            async def receive() -> dict[str, object]:
                await release.wait()
                return {"type": "http.disconnect"}

            async def send(message: dict[str, object]) -> None:
                if message["type"] == "http.response.body":
                    body_reached.set()
                    await release.wait()  # the reader takes nothing yet

            async with anyio.create_task_group() as tg:
                tg.start_soon(app, dict(scope), receive, send)
                await body_reached.wait()
                kept = app.state.light_reads.cached(url_key(scope)) is not None
                release.set()
            return kept

        assert client.portal is not None
        assert client.portal.call(stalled_reader), "the answer was not kept while being sent"
        assert client.get(path.removeprefix("/api")).status_code == 200


@pytest.mark.slow
def test_concurrent_requests_of_one_heavy_answer_build_it_once(tmp_path: Path) -> None:
    """Forty clients asking at once for one run's CSV: one build, forty equal answers."""
    with app_client(tmp_path) as client:
        path = _csv_of_a_run(client)
        app = client.app
        reads = app.state.light_reads
        before = reads.heavy_builds

        async def everyone() -> list[bytes]:
            bodies: list[bytes] = [b""] * 40

            async def one(i: int) -> None:
                bodies[i] = (await call(client, "GET", path))[2]

            async with anyio.create_task_group() as tg:
                for i in range(40):
                    tg.start_soon(one, i)
            return bodies

        assert client.portal is not None
        bodies = client.portal.call(everyone)
        assert reads.heavy_builds - before == 1
        assert len(set(bodies)) == 1 and bodies[0].startswith(b"episode,")
        assert client.get(path.removeprefix("/api")).content == bodies[0]


def _csv_of_a_run(client: TestClient) -> str:
    """The CSV path of a running run with 500 episodes, once the broadcaster has seen them
    (else an answer kept meanwhile is stale at once)."""
    (run,) = create_runs(client, 1)
    claimed = client.post("/worker/claim", json={"worker": "keep:1", "run_id": run["id"]})
    assert claimed.status_code == 200
    rows = {"worker": "keep:1", "episodes": [episode_row(e) for e in range(500)]}
    assert client.post(f"/worker/runs/{run['id']}/results", json=rows).status_code == 200
    broadcaster = client.app.state.broadcaster
    deadline = time.monotonic() + 30
    while broadcaster.changes_since(broadcaster.last_rev):
        assert time.monotonic() < deadline, "the event broadcaster never saw the upload"
        time.sleep(0.02)
    return f"/api/runs/{run['id']}/metrics.csv"
