"""Requests straight into an ASGI app (a ``TestClient``'s, on its portal): for tests that must
hold a response mid-send, as a reader that stops reading does, which no HTTP client can do
deterministically."""

from __future__ import annotations

from typing import Any

from fastapi.testclient import TestClient

Message = dict[str, Any]


def http_scope(
    method: str, path: str, body: bytes = b"", headers: dict[str, str] | None = None
) -> dict[str, Any]:
    """The ASGI scope uvicorn builds for ``method path`` (Host ``localhost``)."""
    raw = [(b"host", b"localhost")]
    raw += [(k.lower().encode(), v.encode()) for k, v in (headers or {}).items()]
    if body:
        raw += [(b"content-type", b"application/json"), (b"content-length", b"%d" % len(body))]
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
        "headers": raw,
        "client": ("127.0.0.1", 50000),
        "server": ("localhost", 80),
    }


async def call(
    client: TestClient,
    method: str,
    path: str,
    body: bytes = b"",
    headers: dict[str, str] | None = None,
) -> tuple[int, dict[bytes, bytes], bytes]:
    """One request into ``client.app``, read to the end: (status, headers, body)."""
    out: dict[str, Any] = {"body": b""}

    async def receive() -> Message:
        return {"type": "http.request", "body": body, "more_body": False}

    async def send(message: Message) -> None:
        if message["type"] == "http.response.start":
            out["status"] = message["status"]
            out["headers"] = dict(message["headers"])
        elif message["type"] == "http.response.body":
            out["body"] += message.get("body", b"")

    await client.app(http_scope(method, path, body, headers), receive, send)
    return out["status"], out["headers"], out["body"]
