"""Claim leases (token hash, local holder) and checkpoint size + SHA-256 on runs.

Revision ID: 0004
Revises: 0003
Create Date: 2026-12-15
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

revision: str = "0004"
down_revision: str | None = "0003"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_COLUMNS = (
    ("lease_hash", sa.String(64)),
    ("lease_local", sa.String(64)),
    ("checkpoint_bytes", sa.Integer()),
    ("checkpoint_sha256", sa.String(64)),
)


def upgrade() -> None:
    # Runs held at upgrade time have no lease token: their holders must claim again.
    for name, type_ in _COLUMNS:
        op.add_column("runs", sa.Column(name, type_, nullable=True))


def downgrade() -> None:
    with op.batch_alter_table("runs") as batch:
        for name, _ in reversed(_COLUMNS):
            batch.drop_column(name)
