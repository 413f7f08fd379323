"""End-to-end fixtures: a real ``ugarl serve`` (``tests/support``) and worker processes."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path

import httpx
import pytest

from .support import TOKEN, LiveServer, WorkerProc


@pytest.fixture
def server_env() -> dict[str, str]:
    """Extra server environment; override in a test module (e.g. a short lease)."""
    return {}


@pytest.fixture
def live_server(tmp_path: Path, server_env: dict[str, str]) -> Iterator[LiveServer]:
    env = {"UGARL_LEASE_SECONDS": "60", "UGARL_EVENTS_POLL_SECONDS": "2", **server_env}
    server = LiveServer(tmp_path / "server", token=TOKEN, env=env).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def api(live_server: LiveServer) -> Iterator[httpx.Client]:
    with live_server.client() as client:
        yield client


@pytest.fixture
def spawn_worker(live_server: LiveServer, tmp_path: Path) -> Iterator[Callable[..., WorkerProc]]:
    """Start worker processes (fast heartbeats and polls); all are killed at teardown."""
    started: list[WorkerProc] = []

    def spawn(*args: str, heartbeat: float = 0.5, poll: float = 0.3) -> WorkerProc:
        w = WorkerProc(
            live_server,
            tmp_path / f"worker-{len(started) + 1}.log",
            ["--heartbeat", str(heartbeat), "--poll", str(poll), *args],
        )
        started.append(w)
        return w

    yield spawn
    for w in started:
        w.kill_group()
