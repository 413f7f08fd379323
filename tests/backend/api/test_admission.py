"""Read admission (``backend/api/admission.py``): while the reads' door is full, reads wait
and then get 503 + Retry-After, and the control plane (health, the worker protocol) is
answered without waiting (issue 21)."""

from __future__ import annotations

from pathlib import Path

import anyio
import pytest
from fastapi.testclient import TestClient

from tests.support.app import app_client
from tests.support.asgi import Message, call, http_scope
from tests.support.records import create_runs


def _with_the_door_held(client: TestClient, then: object) -> object:
    """Runs ``then()`` while one GET (a stalled reader of the run list) holds the only slot."""

    async def main() -> object:
        reached, release = anyio.Event(), anyio.Event()

        async def receive() -> Message:
            await release.wait()
            return {"type": "http.disconnect"}

        async def stalled(message: Message) -> None:
            if message["type"] == "http.response.body":
                reached.set()
                await release.wait()

        async with anyio.create_task_group() as tg:
            tg.start_soon(client.app, http_scope("GET", "/api/runs"), receive, stalled)
            await reached.wait()
            try:
                return await then()  # type: ignore[operator]
            finally:
                release.set()

    assert client.portal is not None
    return client.portal.call(main)


@pytest.mark.slow
def test_reads_wait_then_503_while_health_and_workers_are_answered(tmp_path: Path) -> None:
    with app_client(tmp_path, admitted_reads=1, admission_wait_seconds=0.3) as client:
        (run,) = create_runs(client, 1)
        claimed = client.post("/worker/claim", json={"worker": "door:1", "run_id": run["id"]})
        assert claimed.status_code == 200
        beat = b'{"worker": "door:1", "env_steps": 1, "episodes": 1}'
        lease = claimed.json()["lease"]

        path = f"/api/worker/runs/{run['id']}/heartbeat"

        async def meanwhile() -> list[tuple[int, dict[bytes, bytes], bytes]]:
            return [
                await call(client, "GET", "/api/health"),
                await call(client, "POST", path, beat, {"X-Ugarl-Lease": lease}),
                await call(client, "GET", f"/api/runs/{run['id']}"),
            ]

        health, heartbeat, read = _with_the_door_held(client, meanwhile)  # type: ignore[misc]
        assert health[0] == 200 and heartbeat[0] == 200, (health, heartbeat)
        assert read[0] == 503 and read[1].get(b"retry-after"), read
        # The door is open again once the stalled reader is gone.
        assert client.get(f"/runs/{run['id']}").status_code == 200


def test_beyond_the_queue_a_read_is_refused_at_once(tmp_path: Path) -> None:
    with app_client(tmp_path, admitted_reads=1, admission_queue=0) as client:

        async def meanwhile() -> tuple[int, dict[bytes, bytes], bytes]:
            return await call(client, "GET", "/api/sweeps")

        status, headers, _ = _with_the_door_held(client, meanwhile)  # type: ignore[misc]
        assert status == 503 and headers.get(b"retry-after")
