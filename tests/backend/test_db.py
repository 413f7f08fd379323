"""The database: migrations match the models and upgrade old databases, on both engines."""

from __future__ import annotations

import pytest
from alembic import command
from alembic.autogenerate import compare_metadata
from alembic.migration import MigrationContext
from sqlalchemy import inspect

from backend.db import Database, alembic_config
from backend.models import Base


@pytest.mark.slow
def test_migrations_match_the_models(database_url: str) -> None:
    db = Database.open(database_url)
    try:
        db.migrate()
        db.migrate()  # idempotent
        with db.write_engine.connect() as conn:
            ctx = MigrationContext.configure(conn, opts={"compare_type": True})
            assert compare_metadata(ctx, Base.metadata) == []
        with db.write_engine.connect() as conn:
            cfg = alembic_config()
            cfg.attributes["connection"] = conn
            command.downgrade(cfg, "base")
            assert not inspect(conn).has_table("runs")
            command.upgrade(cfg, "head")
            assert conn.exec_driver_sql("SELECT value FROM change_counter").scalar() == 0
    finally:
        db.dispose()


def test_upgrade_backfills_actor_loss(database_url: str) -> None:
    """Rows stored under revision 0002 get their actor_loss column from their JSON."""
    db = Database.open(database_url)
    try:
        with db.write_engine.connect() as conn:
            cfg = alembic_config()
            cfg.attributes["connection"] = conn
            command.upgrade(cfg, "0002")
            conn.exec_driver_sql(
                "INSERT INTO runs (id, name, tags, config, task, critic, seed, status, attempts, "
                "cancel_requested, env_steps, total_steps, episodes, created_at, updated_at, rev) "
                "VALUES (1, 'r', '[]', '{}', 'reach', 'nn', 0, 'queued', 0, false, 0, 10, 0, "
                "'2026-01-01 00:00:00.000000', '2026-01-01 00:00:00.000000', 1)"
            )
            conn.exec_driver_sql(
                "INSERT INTO episode_metrics (run_id, episode, env_steps, data) "
                """VALUES (1, 0, 50, '{"episode": 0, "env_steps": 50, "actor_loss": -1.5}')"""
            )
            conn.commit()
            command.upgrade(cfg, "head")
            assert conn.exec_driver_sql("SELECT actor_loss FROM episode_metrics").scalar() == -1.5
    finally:
        db.dispose()
