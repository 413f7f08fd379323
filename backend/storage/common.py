"""What every storage module shares: the change counter and looking up a run."""

from __future__ import annotations

import hashlib
import hmac
import secrets
from dataclasses import dataclass, replace
from datetime import datetime

from sqlalchemy import ColumnElement, func, select, type_coerce, update
from sqlalchemy.dialects import postgresql
from sqlalchemy.orm import Session

from backend.db import TOUCHED
from backend.errors import Conflict, Forbidden, NotFound
from backend.models import ChangeCounter, Run, utcnow


def next_rev(session: Session) -> int:
    """The next value of the change counter (see ``models.ChangeCounter``)."""
    value = session.execute(
        update(ChangeCounter)
        .where(ChangeCounter.id == 1)
        .values(value=ChangeCounter.value + 1)
        .returning(ChangeCounter.value)
    ).scalar_one()
    return int(value)


def touch(session: Session, run: Run, now: datetime | None = None) -> None:
    """Mark ``run`` changed: the SSE stream will send it."""
    run.rev = next_rev(session)
    run.updated_at = now or utcnow()
    changed(session, run.id)


def changed(session: Session, run_id: int) -> None:
    """Note that this transaction changes run ``run_id`` (its row, rows or files): once it
    commits, the cached answers about that run are stale (``Database.run_commits``)."""
    session.info.setdefault(TOUCHED, set()).add(run_id)


def get_run(session: Session, run_id: int, *, lock: bool = False) -> Run:
    """The run, or 404. ``lock``: a writer about to change the run locks its row first.

    Lock order of every write transaction on PostgreSQL: the run rows, then their
    metric rows, then the change counter (``touch``). Taken in that order, writers
    never deadlock (SQLite's BEGIN IMMEDIATE ignores the lock).
    """
    if lock:
        run = session.get(Run, run_id, with_for_update={"key_share": True}, populate_existing=True)
    else:
        run = session.get(Run, run_id)
    if run is None:
        raise NotFound(f"run {run_id} not found")
    return run


def has_tag(session: Session, tag: str) -> ColumnElement[bool]:
    """Filter: the run's tags contain ``tag`` (JSONB ``@>`` on PostgreSQL, json_each on SQLite)."""
    if session.get_bind().dialect.name == "postgresql":
        return type_coerce(Run.tags, postgresql.JSONB).contains([tag])
    tags = func.json_each(Run.tags).table_valued("value")
    return select(tags.c.value).where(tags.c.value == tag).exists()


def require_run(session: Session, run_id: int) -> None:
    """404 unless the run exists (without loading it)."""
    if session.scalar(select(Run.id).where(Run.id == run_id)) is None:
        raise NotFound(f"run {run_id} not found")


def new_lease() -> tuple[str, str]:
    """A fresh lease token for a claim and the hash the database keeps of it."""
    token = secrets.token_urlsafe(32)
    return token, lease_hash(token)


def lease_hash(token: str) -> str:
    return hashlib.sha256(token.encode()).hexdigest()


@dataclass(frozen=True)
class LeaseHolder:
    """Who calls on a claimed run: the run, the lease token its claim gave out (None: the call
    carried none) and the worker name the call gives (None: the call names none, so any
    holder's name passes; the lease decides)."""

    run_id: int
    lease: str | None
    worker: str | None = None

    def named(self, worker: str | None) -> LeaseHolder:
        """The same caller, naming itself ``worker``."""
        return replace(self, worker=worker)


def check_lease(run: Run, lease: str | None) -> None:
    """403 without a lease, 409 unless ``lease`` is the one the run's last claim gave out."""
    if not lease:
        raise Forbidden(
            f"run {run.id}: calls on a claimed run must carry its lease (X-Ugarl-Lease)"
        )
    if run.lease_hash is None or not hmac.compare_digest(lease_hash(lease), run.lease_hash):
        raise Conflict(
            f"run {run.id}: this lease is not the run's current one (status {run.status}); "
            "stop working on it"
        )


def held(session: Session, holder: LeaseHolder, *, lock: bool = True) -> Run:
    """The running run, locked (``get_run``), if ``holder.lease`` is its lease (and
    ``holder.worker``, if given, its holder's name), else 403/409. ``lock=False`` in a
    read-only session."""
    run = get_run(session, holder.run_id, lock=lock)
    check_lease(run, holder.lease)
    worker = holder.worker
    if run.status != "running" or (worker is not None and run.worker != worker):
        raise Conflict(
            f"run {holder.run_id} is not held by worker {worker!r} (status {run.status}, "
            f"worker {run.worker!r}); stop working on it"
        )
    return run
