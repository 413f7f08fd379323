"""Read admission (``backend/api/admission.py``): while the reads' door is full, reads wait
and then get 503 + Retry-After, and the control plane (health, the worker protocol) is
answered without waiting (issue 21)."""

from __future__ import annotations

from pathlib import Path

import anyio
from fastapi.testclient import TestClient

from tests.support.app import app_client
from tests.support.records import create_runs

Message = dict[str, object]


def _scope(
    method: str, path: str, body: bytes = b"", lease: str | None = None
) -> dict[str, object]:
    headers = [(b"host", b"localhost")]
    if lease is not None:
        headers.append((b"x-ugarl-lease", lease.encode()))
    if body:
        headers += [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
    return {
        "type": "http",
        "asgi": {"version": "3.0"},
        "http_version": "1.1",
        "method": method,
        "scheme": "http",
        "path": path,
        "raw_path": path.encode(),
        "query_string": b"",
        "root_path": "",
        "headers": headers,
        "client": ("127.0.0.1", 50000),
        "server": ("localhost", 80),
    }


async def _call(
    client: TestClient, method: str, path: str, body: bytes = b"", lease: str | None = None
) -> tuple[int, dict]:
    """One request straight into the app: (status, headers)."""
    out: dict[str, object] = {}

    async def receive() -> Message:
        return {"type": "http.request", "body": body, "more_body": False}

    async def send(message: Message) -> None:
        if message["type"] == "http.response.start":
            out["status"] = message["status"]
            out["headers"] = dict(message["headers"])  # type: ignore[arg-type]

    await client.app(_scope(method, path, body, lease), receive, send)
    return out["status"], out["headers"]  # type: ignore[return-value]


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
            tg.start_soon(client.app, _scope("GET", "/api/runs"), receive, stalled)
            await reached.wait()
            try:
                return await then()  # type: ignore[operator]
            finally:
                release.set()

    assert client.portal is not None
    return client.portal.call(main)


def test_reads_wait_then_503_while_health_and_workers_are_answered(tmp_path: Path) -> None:
    with app_client(tmp_path, admitted_reads=1, admission_wait_seconds=0.3) as client:
        (run,) = create_runs(client, 1)
        claimed = client.post("/worker/claim", json={"worker": "door:1", "run_id": run["id"]})
        assert claimed.status_code == 200
        beat = b'{"worker": "door:1", "env_steps": 1, "episodes": 1}'
        lease = claimed.json()["lease"]

        async def meanwhile() -> list[tuple[int, dict]]:
            return [
                await _call(client, "GET", "/api/health"),
                await _call(client, "POST", f"/api/worker/runs/{run['id']}/heartbeat", beat, lease),
                await _call(client, "GET", f"/api/runs/{run['id']}"),
            ]

        health, heartbeat, read = _with_the_door_held(client, meanwhile)  # type: ignore[misc]
        assert health[0] == 200 and heartbeat[0] == 200, (health, heartbeat)
        assert read[0] == 503 and read[1].get(b"retry-after"), read
        # The door is open again once the stalled reader is gone.
        assert client.get(f"/runs/{run['id']}").status_code == 200


def test_beyond_the_queue_a_read_is_refused_at_once(tmp_path: Path) -> None:
    with app_client(tmp_path, admitted_reads=1, admission_queue=0) as client:

        async def meanwhile() -> tuple[int, dict]:
            return await _call(client, "GET", "/api/sweeps")

        status, headers = _with_the_door_held(client, meanwhile)  # type: ignore[misc]
        assert status == 503 and headers.get(b"retry-after")
