"""What every storage module shares: the change counter and looking up a run."""

from __future__ import annotations

from datetime import datetime

from sqlalchemy import select, update
from sqlalchemy.orm import Session

from backend.errors import Conflict, NotFound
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


def get_run(session: Session, run_id: int) -> Run:
    """The run, or 404."""
    run = session.get(Run, run_id)
    if run is None:
        raise NotFound(f"run {run_id} not found")
    return run


def require_run(session: Session, run_id: int) -> None:
    """404 unless the run exists (without loading it)."""
    if session.scalar(select(Run.id).where(Run.id == run_id)) is None:
        raise NotFound(f"run {run_id} not found")


def held(session: Session, run_id: int, worker: str) -> Run:
    """The run if ``worker`` holds its lease, else 409 (the lease went elsewhere)."""
    run = get_run(session, run_id)
    if run.status != "running" or run.worker != worker:
        raise Conflict(
            f"run {run_id} is not held by worker {worker!r} (status {run.status}, "
            f"worker {run.worker!r}); stop working on it"
        )
    return run
