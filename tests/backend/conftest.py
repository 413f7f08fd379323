"""Fixtures of the backend tests (the server and helpers live in ``apitest.py``)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import pytest
from apitest import Server


@pytest.fixture
def start_server(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    """Factory: ``start_server(token=..., env=...)``; every server is stopped at teardown."""
    servers: list[Server] = []

    def start(**kw: Any) -> Server:
        server = Server(tmp_path / f"server{len(servers)}", **kw).start()
        servers.append(server)
        return server

    yield start
    for s in servers:
        s.stop()


@pytest.fixture(scope="module")
def shared_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    """One open (token-less) server per test module."""
    server = Server(tmp_path_factory.mktemp("shared")).start()
    yield server
    server.stop()


@pytest.fixture
def api(shared_server: Server) -> Iterator[httpx.Client]:
    with shared_server.client() as client:
        yield client
