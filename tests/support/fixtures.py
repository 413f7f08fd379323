"""pytest fixtures of the harness; a conftest imports the ones it uses."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.db import Database
from tests.support.app import app_client, open_database
from tests.support.server import LiveServer


@pytest.fixture
def start_server(tmp_path: Path) -> Iterator[Callable[..., LiveServer]]:
    """Factory: ``start_server(token=..., workers=..., env=...)``; all are stopped at teardown."""
    servers: list[LiveServer] = []

    def start(**kw: Any) -> LiveServer:
        server = LiveServer(tmp_path / f"server{len(servers)}", **kw)
        servers.append(server)
        return server.start()

    yield start
    for s in servers:
        s.stop()


@pytest.fixture(scope="module")
def shared_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One open (token-less, worker-less) server per test module."""
    server = LiveServer(tmp_path_factory.mktemp("shared")).start()
    yield server
    server.stop()


@pytest.fixture
def app(tmp_path: Path) -> Iterator[TestClient]:
    """The app in-process on a fresh database: a ``TestClient`` of ``/api``."""
    with app_client(tmp_path / "app") as client:
        yield client


@pytest.fixture
def db(tmp_path: Path) -> Iterator[Database]:
    """A migrated SQLite file for storage-layer tests."""
    with open_database(tmp_path) as database:
        yield database
