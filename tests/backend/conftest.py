"""Fixtures of the backend tests: the harness of ``tests/support``.

Every backend test runs on SQLite and on a real PostgreSQL server with the same
assertions (the module-scoped ``store`` parameter); a test marked
``single_store`` runs once (it checks SQLite's own files or picks its databases).
"""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from tests.support.fixtures import (
    STORES,
    app,
    database_url,
    db,
    postgres_cluster,
    shared_server,
    start_server,
    store,
)
from tests.support.server import LiveServer

__all__ = [
    "app",
    "database_url",
    "db",
    "postgres_cluster",
    "shared_server",
    "start_server",
    "store",
]


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers", "single_store: runs once (it checks SQLite files or picks its own databases)"
    )


def pytest_generate_tests(metafunc: pytest.Metafunc) -> None:
    if "store" in metafunc.fixturenames:
        once = metafunc.definition.get_closest_marker("single_store")
        metafunc.parametrize("store", ["sqlite"] if once else STORES, indirect=True, scope="module")


@pytest.fixture(scope="module", autouse=True)
def _every_test_has_a_store(store: str) -> str:
    """Pulls ``store`` into every backend test, so each runs on both engines."""
    return store


@pytest.fixture
def api(shared_server: LiveServer) -> Iterator[httpx.Client]:
    """A client of the module's shared server."""
    with shared_server.client() as client:
        yield client
