"""SQLAlchemy 2 models of the experiment store.

``Sweep`` 1-n ``Run`` 1-n ``EpisodeMetric`` / ``EvalMetric`` / ``Grid``. The metric
tables key on (run, index) so uploads are idempotent upserts, keep the columns
that filters and the compare maths read as real columns, and the full record as
JSON text (``data``) so ``GET /metrics`` can concatenate stored rows instead of
rebuilding dicts.

Keep ``migrations/versions`` in step with this file; ``tests/backend`` checks
that the migrated schema matches these models.
"""

from __future__ import annotations

from datetime import UTC, datetime
from typing import Any

from sqlalchemy import (
    JSON,
    BigInteger,
    CheckConstraint,
    DateTime,
    Float,
    ForeignKey,
    Index,
    Integer,
    LargeBinary,
    String,
    Text,
    TypeDecorator,
)
from sqlalchemy.dialects.postgresql import JSONB
from sqlalchemy.engine import Dialect
from sqlalchemy.orm import DeclarativeBase, Mapped, mapped_column, relationship

from worker.contract.statuses import RUN_STATUSES, SUCCEEDED


def utcnow() -> datetime:
    """The current time, timezone-aware UTC (the only clock the service uses)."""
    return datetime.now(UTC)


class UTCDateTime(TypeDecorator[datetime]):
    """Stores naive UTC in SQLite, returns aware UTC datetimes.

    SQLite has no time zones; storing one fixed format keeps string comparison
    (lease expiry) equal to time comparison.
    """

    impl = DateTime
    cache_ok = True

    def process_bind_param(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        if value is None:
            return None
        if value.tzinfo is None:
            raise ValueError("naive datetime given to a UTC column")
        return value.astimezone(UTC).replace(tzinfo=None)

    def process_result_value(self, value: datetime | None, dialect: Dialect) -> datetime | None:
        return None if value is None else value.replace(tzinfo=UTC)


#: JSON columns: JSON text in SQLite, binary JSONB (indexable, ``@>``) in PostgreSQL.
JSONColumn = JSON().with_variant(JSONB(), "postgresql")


class Base(DeclarativeBase):
    type_annotation_map = {  # noqa: RUF012 - SQLAlchemy reads this class attribute
        datetime: UTCDateTime(),
        dict[str, Any]: JSONColumn,
        list[Any]: JSONColumn,
    }


class ChangeCounter(Base):
    """One row: a counter that never goes down; every run change takes the next value.

    The SSE broadcaster polls ``runs.rev > last_seen``. Values are drawn inside
    write transactions (serialised by BEGIN IMMEDIATE), so commit order equals
    rev order and a poller never skips a change; a separate table (rather than
    ``max(runs.rev)``) keeps the counter monotonic across deletions.
    """

    __tablename__ = "change_counter"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    value: Mapped[int] = mapped_column(Integer, default=0)


class Sweep(Base):
    __tablename__ = "sweeps"

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    name: Mapped[str | None] = mapped_column(String(200))
    tags: Mapped[list[Any]] = mapped_column(default=list)
    base: Mapped[dict[str, Any]] = mapped_column(default=dict)
    grid: Mapped[dict[str, Any]] = mapped_column(default=dict)
    created_at: Mapped[datetime] = mapped_column(default=utcnow, index=True)

    runs: Mapped[list[Run]] = relationship(back_populates="sweep", passive_deletes=True)


class Run(Base):
    __tablename__ = "runs"
    __table_args__ = (
        CheckConstraint(
            "status IN (" + ", ".join(f"'{s}'" for s in RUN_STATUSES) + ")",
            name="ck_runs_status",
        ),
        # Claims pick the oldest queued run; lease checks scan running runs by expiry.
        Index("ix_runs_status_id", "status", "id"),
        Index("ix_runs_status_lease", "status", "lease_expires_at"),
    )

    id: Mapped[int] = mapped_column(Integer, primary_key=True)
    sweep_id: Mapped[int | None] = mapped_column(
        ForeignKey("sweeps.id", ondelete="CASCADE"), index=True
    )
    name: Mapped[str] = mapped_column(String(300))
    tags: Mapped[list[Any]] = mapped_column(default=list)
    config: Mapped[dict[str, Any]] = mapped_column()
    # Copies of config fields the run list filters on, so filters use indexes.
    task: Mapped[str] = mapped_column(String(40), index=True)
    critic: Mapped[str] = mapped_column(String(40), index=True)
    seed: Mapped[int] = mapped_column(Integer)

    status: Mapped[str] = mapped_column(String(16), default="queued")
    attempts: Mapped[int] = mapped_column(Integer, default=0)
    worker: Mapped[str | None] = mapped_column(String(200))
    # Where the current or last attempt ran when an executor's cluster placed it (Ray node, task).
    node_id: Mapped[str | None] = mapped_column(String(100))
    node_ip: Mapped[str | None] = mapped_column(String(100))
    task_id: Mapped[str | None] = mapped_column(String(100))
    lease_expires_at: Mapped[datetime | None] = mapped_column()
    #: SHA-256 (hex) of the lease token given at claim; its holder's calls must carry it.
    lease_hash: Mapped[str | None] = mapped_column(String(64))
    #: The server instance whose own local worker holds the lease (None: any other worker).
    lease_local: Mapped[str | None] = mapped_column(String(64))
    cancel_requested: Mapped[bool] = mapped_column(default=False)

    env_steps: Mapped[int] = mapped_column(Integer, default=0)
    total_steps: Mapped[int] = mapped_column(Integer)
    episodes: Mapped[int] = mapped_column(Integer, default=0)
    latest_test_success: Mapped[float | None] = mapped_column(Float)

    error: Mapped[str | None] = mapped_column(Text)
    traceback: Mapped[str | None] = mapped_column(Text)
    code_version: Mapped[str | None] = mapped_column(String(100))
    #: The run whose final checkpoint this one continued (``storage.runs.continue_run``).
    #: A plain id, no foreign key: it stays as history when that run is deleted.
    continued_from: Mapped[int | None] = mapped_column(Integer)

    checkpoint_episode: Mapped[int | None] = mapped_column(Integer)
    #: Relative to the data dir and generated by the server, never from user input.
    checkpoint_path: Mapped[str | None] = mapped_column(String(300))
    #: Size and SHA-256 (hex) of the checkpoint as uploaded, checked at every download.
    # BIGINT on PostgreSQL (int4 ends at 2 GiB - 1); SQLite integers are 64-bit.
    checkpoint_bytes: Mapped[int | None] = mapped_column(
        BigInteger().with_variant(Integer(), "sqlite")
    )
    checkpoint_sha256: Mapped[str | None] = mapped_column(String(64))

    created_at: Mapped[datetime] = mapped_column(default=utcnow)
    started_at: Mapped[datetime | None] = mapped_column()
    finished_at: Mapped[datetime | None] = mapped_column()
    updated_at: Mapped[datetime] = mapped_column(default=utcnow)
    rev: Mapped[int] = mapped_column(Integer, default=0, index=True)

    sweep: Mapped[Sweep | None] = relationship(back_populates="runs")

    @property
    def continuable(self) -> bool:
        """Whether ``POST /runs/{id}/continue`` can train it on: succeeded, with its final
        checkpoint (``storage.runs.continue_run`` also checks the file is intact)."""
        return (
            self.status == SUCCEEDED
            and self.checkpoint_path is not None
            and self.checkpoint_episode is not None
        )


#: The real metric columns of ``episode_metrics``, in the covering index's order.
EPISODE_METRIC_COLUMNS = (
    "success",
    "return",
    "critic_loss",
    "actor_loss",
    "q_mean",
    "sigma_mean",
    "collisions",
)


class EpisodeMetric(Base):
    """One training episode's record (keys in ``worker/contract/records.py``)."""

    __tablename__ = "episode_metrics"
    __table_args__ = (
        # Covering index for compare: a run's curve is read from index pages
        # (~70 bytes a row) without touching the rows and their JSON.
        Index(
            "ix_episode_metrics_curves",
            "run_id",
            "episode",
            "env_steps",
            *EPISODE_METRIC_COLUMNS,
        ),
    )

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    episode: Mapped[int] = mapped_column(Integer, primary_key=True)
    env_steps: Mapped[int] = mapped_column(Integer)
    success: Mapped[float | None] = mapped_column(Float)
    return_: Mapped[float | None] = mapped_column("return", Float)
    critic_loss: Mapped[float | None] = mapped_column(Float)
    actor_loss: Mapped[float | None] = mapped_column(Float)
    q_mean: Mapped[float | None] = mapped_column(Float)
    sigma_mean: Mapped[float | None] = mapped_column(Float)
    collisions: Mapped[int | None] = mapped_column(Integer)
    #: The full record as JSON text, returned verbatim by GET /metrics.
    data: Mapped[str] = mapped_column(Text)


class EvalMetric(Base):
    """One evaluation epoch's record."""

    __tablename__ = "eval_metrics"
    __table_args__ = (
        Index("ix_eval_metrics_run_episode", "run_id", "episode"),
        # Covering index for compare (see EpisodeMetric).
        Index(
            "ix_eval_metrics_curves",
            "run_id",
            "epoch",
            "env_steps",
            "test_success",
            "safe_success",
            "test_return",
        ),
    )

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    epoch: Mapped[int] = mapped_column(Integer, primary_key=True)
    episode: Mapped[int] = mapped_column(Integer)
    env_steps: Mapped[int] = mapped_column(Integer)
    test_success: Mapped[float | None] = mapped_column(Float)
    safe_success: Mapped[float | None] = mapped_column(Float)
    test_return: Mapped[float | None] = mapped_column(Float)
    data: Mapped[str] = mapped_column(Text)


class Grid(Base):
    """An uncertainty grid: sigma of Q over a plane of goals, float32 row-major."""

    __tablename__ = "grids"

    run_id: Mapped[int] = mapped_column(ForeignKey("runs.id", ondelete="CASCADE"), primary_key=True)
    episode: Mapped[int] = mapped_column(Integer, primary_key=True)
    rows: Mapped[int] = mapped_column(Integer)
    cols: Mapped[int] = mapped_column(Integer)
    extent: Mapped[list[Any]] = mapped_column()
    values: Mapped[bytes] = mapped_column(LargeBinary)
    #: height, initial_pos, goal, obstacle and any further keys of the record.
    markers: Mapped[dict[str, Any]] = mapped_column(default=dict)
