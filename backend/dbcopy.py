"""``ugarl db copy``: every row of one experiment database into another (SQLite <-> PostgreSQL).

A lab moving from ``experiments.db`` to a shared PostgreSQL keeps its history:
sweeps, runs (with their checkpoint references), episode and evaluation rows,
grids and the change counter. The source is read inside one read transaction (a
consistent snapshot even while a server writes to it); the target is written in
one transaction, so a failed copy leaves it empty. Checkpoint *files* stay in the
data folder (``UGARL_DATA_DIR``): the runs refer to them by relative path, so the
new server must use the same folder.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from alembic.runtime.migration import MigrationContext
from alembic.script import ScriptDirectory
from sqlalchemy import Connection, Table, func, select, text, update

from backend.db import Database, alembic_config
from backend.models import Base, ChangeCounter, EpisodeMetric, EvalMetric, Grid, Run, Sweep

#: Tables in foreign-key order (parents first).
TABLES: tuple[Table, ...] = tuple(
    Base.metadata.tables[m.__tablename__] for m in (Sweep, Run, EpisodeMetric, EvalMetric, Grid)
)
#: The tables with a serial id.
SERIAL: tuple[Table, ...] = TABLES[:2]
#: Rows per INSERT batch.
BATCH = 2000


class CopyError(RuntimeError):
    """A copy the tool refuses to start (nothing was written)."""


def _revision(connection: Connection) -> str | None:
    return MigrationContext.configure(connection).get_current_revision()


def _head() -> str | None:
    return ScriptDirectory.from_config(alembic_config()).get_current_head()


def where(url: str) -> str:
    """The URL without its credentials, for messages."""
    head, sep, tail = url.partition("@")
    return f"{head.split('://', 1)[0]}://{tail}" if sep else url


def copy_database(
    source_url: str, target_url: str, progress: Callable[[str, int], None] | None = None
) -> dict[str, int]:
    """Copy every row from ``source_url`` into the empty, migrated ``target_url``.

    Returns the rows copied per table (plus ``checkpoints``: runs that refer to a
    checkpoint file). Refuses a source that is not at the newest schema revision
    (``ugarl db migrate`` it first) and a target that already holds runs or sweeps.
    """
    source, target = Database.open(source_url), Database.open(target_url)
    try:
        head = _head()
        with source.read_engine.connect() as src:
            revision = _revision(src)
            if revision != head:
                raise CopyError(
                    f"source {where(source_url)} is at schema revision {revision}, not {head}: "
                    f"run `ugarl db migrate --database-url <source>` first"
                )
        target.migrate()
        counts: dict[str, int] = {}
        with source.read_engine.connect() as src, target.write_engine.begin() as dst:
            for table in SERIAL:
                n = dst.scalar(select(func.count()).select_from(table)) or 0
                if n:
                    raise CopyError(
                        f"target {where(target_url)} already holds {n} rows in {table.name}; "
                        "copy into an empty database"
                    )
            for table in TABLES:
                counts[table.name] = _copy_table(src, dst, table, progress)
            value = src.scalar(select(ChangeCounter.value).where(ChangeCounter.id == 1)) or 0
            dst.execute(update(ChangeCounter).where(ChangeCounter.id == 1).values(value=value))
            if dst.dialect.name == "postgresql":
                advance_sequences(dst)
            counts["checkpoints"] = (
                src.scalar(
                    select(func.count()).select_from(Run).where(Run.checkpoint_path.is_not(None))
                )
                or 0
            )
        return counts
    finally:
        source.dispose()
        target.dispose()


def _copy_table(
    src: Connection, dst: Connection, table: Table, progress: Callable[[str, int], None] | None
) -> int:
    key = list(table.primary_key.columns)
    result = src.execution_options(yield_per=BATCH).execute(select(table).order_by(*key))
    copied = 0
    for rows in result.partitions():
        batch: list[dict[str, Any]] = [dict(r._mapping) for r in rows]
        dst.execute(table.insert(), batch)
        copied += len(batch)
        if progress is not None:
            progress(table.name, copied)
    return copied


def advance_sequences(dst: Connection) -> None:
    """Rows were inserted with their ids: move each serial sequence past the largest."""
    for table in SERIAL:
        dst.execute(
            text(
                f"SELECT setval(pg_get_serial_sequence('{table.name}', 'id'), "
                f"COALESCE((SELECT MAX(id) FROM {table.name}), 0) + 1, false)"
            )
        )
