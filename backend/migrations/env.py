"""Alembic environment: migrates the connection handed over by ``backend.db.upgrade``.

Run from a shell with ``alembic -c backend/migrations/alembic.ini upgrade head``
(``DATABASE_URL`` or the ini's ``sqlalchemy.url`` names the database).
"""

from __future__ import annotations

import os

from alembic import context
from sqlalchemy.engine import Connection

from backend.models import Base

config = context.config
target_metadata = Base.metadata


def run_migrations_offline() -> None:
    """Emit SQL to stdout (``alembic upgrade head --sql``)."""
    context.configure(
        url=os.environ.get("DATABASE_URL") or config.get_main_option("sqlalchemy.url"),
        target_metadata=target_metadata,
        literal_binds=True,
        render_as_batch=True,
    )
    with context.begin_transaction():
        context.run_migrations()


def run_migrations_online() -> None:
    connection = config.attributes.get("connection")
    if connection is not None:
        _run(connection)
        return
    # Standalone CLI use: open the database with the service's own pragmas.
    from backend.db import Database

    url = os.environ.get("DATABASE_URL") or config.get_main_option("sqlalchemy.url")
    if not url:
        raise RuntimeError("set DATABASE_URL or sqlalchemy.url")
    db = Database.open(url)
    try:
        with db.write_engine.connect() as conn:
            _run(conn)
    finally:
        db.dispose()


def _run(connection: Connection) -> None:
    # render_as_batch: SQLite cannot ALTER most things; batch mode copies tables.
    context.configure(connection=connection, target_metadata=target_metadata, render_as_batch=True)
    with context.begin_transaction():
        context.run_migrations()
    # Commit what begin_transaction left open on an externally supplied connection.
    if connection.in_transaction():
        connection.commit()


if context.is_offline_mode():
    run_migrations_offline()
else:
    run_migrations_online()
