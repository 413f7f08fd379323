"""Covering indexes for compare: curves read from index pages, not from rows with JSON.

Revision ID: 0002
Revises: 0001
Create Date: 2026-12-13
"""

from __future__ import annotations

from collections.abc import Sequence

from alembic import op

revision: str = "0002"
down_revision: str | None = "0001"
branch_labels: str | Sequence[str] | None = None
depends_on: str | Sequence[str] | None = None


def upgrade() -> None:
    op.create_index(
        "ix_episode_metrics_curves",
        "episode_metrics",
        ["run_id", "episode", "env_steps", "success", "return", "critic_loss", "q_mean",
         "sigma_mean", "collisions"],
    )  # fmt: skip
    op.create_index(
        "ix_eval_metrics_curves",
        "eval_metrics",
        ["run_id", "epoch", "env_steps", "test_success", "safe_success", "test_return"],
    )


def downgrade() -> None:
    op.drop_index("ix_eval_metrics_curves", table_name="eval_metrics")
    op.drop_index("ix_episode_metrics_curves", table_name="episode_metrics")
