"""PostgreSQL: every change-counter update notifies ``ugarl_changes`` (the SSE feed wakes at once).

SQLite has no notifications: its broadcaster keeps polling. On PostgreSQL the poll
stays too (as the fallback and the source of truth); the notification only ends its
wait early.

Revision ID: 0007
Revises: 0006
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0007"
down_revision: str | None = "0006"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: The channel ``backend.events`` listens on.
CHANNEL = "ugarl_changes"


def upgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute(
        "CREATE OR REPLACE FUNCTION ugarl_notify_change() RETURNS trigger LANGUAGE plpgsql AS "
        f"$$ BEGIN PERFORM pg_notify('{CHANNEL}', NEW.value::text); RETURN NULL; END $$"
    )
    op.execute(
        "CREATE TRIGGER change_counter_notify AFTER UPDATE ON change_counter "
        "FOR EACH ROW EXECUTE FUNCTION ugarl_notify_change()"
    )


def downgrade() -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    op.execute("DROP TRIGGER IF EXISTS change_counter_notify ON change_counter")
    op.execute("DROP FUNCTION IF EXISTS ugarl_notify_change()")
