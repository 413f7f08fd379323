"""PostgreSQL column types: JSON columns as JSONB (binary, indexable, ``@>``) and
``runs.checkpoint_bytes`` as BIGINT (a checkpoint may reach 2 GiB, past int4). Nothing
changes on SQLite, whose integers are 64-bit already.

Revision ID: 0006
Revises: 0005
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0006"
down_revision: str | None = "0005"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

#: table -> its JSON columns (``backend.models.JSONColumn``).
JSON_COLUMNS = {
    "sweeps": ("tags", "base", "grid"),
    "runs": ("tags", "config"),
    "grids": ("extent", "markers"),
}


def _retype(json: str, integer: str) -> None:
    if op.get_bind().dialect.name != "postgresql":
        return
    for table, columns in JSON_COLUMNS.items():
        changes = ", ".join(f"ALTER COLUMN {c} TYPE {json} USING {c}::{json}" for c in columns)
        op.execute(f"ALTER TABLE {table} {changes}")
    op.execute(f"ALTER TABLE runs ALTER COLUMN checkpoint_bytes TYPE {integer}")


def upgrade() -> None:
    _retype("jsonb", "bigint")


def downgrade() -> None:
    _retype("json", "integer")
