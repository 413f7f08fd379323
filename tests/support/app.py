"""The service in-process: the real app on a real database, without a subprocess.

:func:`app_client` runs the app's lifespan (migration, restart recovery, lease
loop) inside FastAPI's ``TestClient``; :func:`open_database` gives the storage
layer a migrated database for unit tests.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from fastapi.testclient import TestClient

from backend.app import create_app
from backend.db import Database
from backend.settings import Settings
from tests.support.leases import keep_leases
from tests.support.stores import new_database_url


def settings_for(tmp: Path, **overrides: Any) -> Settings:
    """Settings for a server whose database and data folder live in ``tmp``."""
    values: dict[str, Any] = {
        "database_url": new_database_url(tmp),
        "data_dir": tmp / "data",
        "token": None,
        "events_poll_seconds": 0.2,
        **overrides,
    }
    return Settings(**values)


@contextmanager
def app_client(
    tmp: Path, *, token: str | None = None, leases: bool = True, **overrides: Any
) -> Iterator[TestClient]:
    """A ``TestClient`` of ``/api`` (bearer token set when given) on a fresh app in ``tmp``;
    it keeps the lease of every run it claims unless ``leases=False`` (``tests.support.leases``).
    """
    app = create_app(settings_for(tmp, token=token, **overrides))
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    # A Host the server answers to (backend.security.HostGuard), as a browser's would be.
    with TestClient(app, base_url="http://localhost/api", headers=headers) as client:
        yield keep_leases(client) if leases else client


def head_revision() -> str | None:
    """The newest Alembic revision of ``backend/migrations``."""
    from alembic.script import ScriptDirectory

    from backend.db import alembic_config

    return ScriptDirectory.from_config(alembic_config()).get_current_head()


@contextmanager
def open_database(tmp: Path) -> Iterator[Database]:
    """A migrated database of the current store (files in ``tmp``), disposed afterwards."""
    db = Database.open(new_database_url(tmp))
    try:
        db.migrate()
        yield db
    finally:
        db.dispose()
