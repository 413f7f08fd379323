"""pytest fixtures of the harness; a conftest imports the ones it uses.

``store`` is module-scoped and parametrized by the backend conftest over
``sqlite`` and ``postgresql``; fixtures that make servers depend on it, so each
engine gets its own.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from backend.db import Database
from tests.support.app import app_client, open_database
from tests.support.postgres import PostgresCluster
from tests.support.server import LiveServer
from tests.support.stores import databases_from, new_database_url

ALL_STORES = ("sqlite", "postgresql")
#: The engines the backend tests run on: both by default (``make test``, CI); ``make check``
#: sets ``UGARL_TEST_STORES=sqlite`` for a fast loop.
STORES = tuple(os.environ.get("UGARL_TEST_STORES", ",".join(ALL_STORES)).split(","))
if not STORES or not set(STORES) <= set(ALL_STORES):
    raise ValueError(f"UGARL_TEST_STORES={','.join(STORES)}: give some of {', '.join(ALL_STORES)}")


@pytest.fixture(scope="session")
def postgres_cluster() -> Iterator[PostgresCluster]:
    """One throwaway PostgreSQL server for the session (each test server gets a database)."""
    cluster = PostgresCluster().start()
    yield cluster
    cluster.stop()


@pytest.fixture(scope="module")
def store(request: pytest.FixtureRequest) -> Iterator[str]:
    """``sqlite`` or ``postgresql``: where this module's servers and apps keep their data."""
    engine = getattr(request, "param", "sqlite")
    if engine == "sqlite":
        yield engine
        return
    cluster: PostgresCluster = request.getfixturevalue("postgres_cluster")
    made: list[str] = []

    def new(_tmp: Path) -> str:
        made.append(cluster.create_database())
        return made[-1]

    with databases_from(new):
        yield engine
    cluster.drop_databases(made)  # keeps the throwaway cluster small over the session


@pytest.fixture
def database_url(store: str, tmp_path: Path) -> str:
    """A fresh, empty database of the current store."""
    return new_database_url(tmp_path)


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
def shared_server(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One open (token-less, worker-less) server per test module."""
    server = LiveServer(tmp_path_factory.mktemp("shared")).start()
    yield server
    server.stop()


@pytest.fixture
def app(store: str, tmp_path: Path) -> Iterator[TestClient]:
    """The app in-process on a fresh database: a ``TestClient`` of ``/api``."""
    with app_client(tmp_path / "app") as client:
        yield client


@pytest.fixture
def db(store: str, tmp_path: Path) -> Iterator[Database]:
    """A migrated database of the current store for storage-layer tests."""
    with open_database(tmp_path) as database:
        yield database
