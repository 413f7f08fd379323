"""``actor_loss`` as a real column (the UI compares it) inside the curve index.

Revision ID: 0003
Revises: 0002
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

import sqlalchemy as sa
from alembic import op

from backend.db import json_number_sql

revision: str = "0003"
down_revision: str | None = "0002"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None

_BEFORE = ["run_id", "episode", "env_steps", "success", "return", "critic_loss", "q_mean",
           "sigma_mean", "collisions"]  # fmt: skip
_AFTER = ["run_id", "episode", "env_steps", "success", "return", "critic_loss", "actor_loss",
          "q_mean", "sigma_mean", "collisions"]  # fmt: skip


def upgrade() -> None:
    op.add_column("episode_metrics", sa.Column("actor_loss", sa.Float(), nullable=True))
    # Rows stored before this revision keep the value in their JSON.
    value = json_number_sql(op.get_bind().dialect.name, "data", "actor_loss")
    op.execute(f"UPDATE episode_metrics SET actor_loss = {value}")
    op.drop_index("ix_episode_metrics_curves", table_name="episode_metrics")
    op.create_index("ix_episode_metrics_curves", "episode_metrics", _AFTER)


def downgrade() -> None:
    op.drop_index("ix_episode_metrics_curves", table_name="episode_metrics")
    op.create_index("ix_episode_metrics_curves", "episode_metrics", _BEFORE)
    with op.batch_alter_table("episode_metrics") as batch:
        batch.drop_column("actor_loss")
