"""A real ``ugarl serve`` (``tests/support``) for the HTTP client's tests."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest

from tests.support.server import TOKEN, LiveServer


@pytest.fixture
def live_server(tmp_path: Path) -> Iterator[LiveServer]:
    env = {"UGARL_LEASE_SECONDS": "60", "UGARL_EVENTS_POLL_SECONDS": "2"}
    server = LiveServer(tmp_path / "server", token=TOKEN, env=env).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture
def api(live_server: LiveServer) -> Iterator[httpx.Client]:
    with live_server.client() as client:
        yield client
