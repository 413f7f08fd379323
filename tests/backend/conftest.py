"""Fixtures of the backend tests: the harness of ``tests/support``."""

from __future__ import annotations

from collections.abc import Iterator

import httpx
import pytest

from tests.support.fixtures import app, db, shared_server, start_server
from tests.support.server import LiveServer

__all__ = ["app", "db", "shared_server", "start_server"]


@pytest.fixture
def api(shared_server: LiveServer) -> Iterator[httpx.Client]:
    """A client of the module's shared server."""
    with shared_server.client() as client:
        yield client
