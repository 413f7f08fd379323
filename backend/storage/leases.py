"""Leases: the worker's side of the state machine (claim, heartbeat, expiry, finish).

A running run is held by one worker until its lease expires; every call of the
holder extends it. A server restart requeues only the runs of local worker
processes that are gone, so remote workers keep training through it.
"""

from __future__ import annotations

import logging
import os
import socket
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from backend.models import EpisodeMetric, EvalMetric, Grid, Run, utcnow
from backend.settings import Settings
from backend.storage.common import get_run, held, next_rev, touch
from backend.storage.results import latest_test_success

log = logging.getLogger("ugarl.backend")


def expire_leases(session: Session, settings: Settings, now: datetime | None = None) -> list[Run]:
    """Requeue running runs whose lease expired, or fail them after ``max_attempts``.

    Does not commit: callers run it inside their own transaction (claim) or
    commit it (the periodic check).
    """
    now = now or utcnow()
    expired = session.scalars(
        select(Run).where(Run.status == "running", Run.lease_expires_at < now)
    ).all()
    for run in expired:
        worker = run.worker
        if run.cancel_requested:
            run.status = "cancelled"
            run.finished_at = now
        elif run.attempts >= settings.max_attempts:
            run.status = "failed"
            run.finished_at = now
            run.error = (
                f"lease expired: worker {worker} stopped heartbeating; gave up after "
                f"{run.attempts} attempts (max_attempts={settings.max_attempts})"
            )
        else:
            run.status = "queued"
        run.worker = None
        run.lease_expires_at = None
        touch(session, run, now)
        log.warning("run %s: lease of %s expired -> %s", run.id, worker, run.status)
    return list(expired)


def worker_process_gone(worker: str | None, host: str | None = None) -> bool:
    """Whether ``worker`` names a process of this machine that no longer exists.

    Workers name themselves ``host:pid``. A worker on another host, a live
    process here, or a name of another form is not known to be gone: its lease
    decides.
    """
    if not worker:
        return True
    name, _, pid = worker.rpartition(":")
    if name != (host or socket.gethostname()) or not pid.isdigit():
        return False
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return True
    except (PermissionError, OverflowError):
        return False
    return False


def recover_interrupted(session: Session, settings: Settings) -> int:
    """At server start: decide what happens to the runs a previous stop left ``running``.

    A run whose worker was a process of this machine that is gone (the server's
    own local workers stop with it) goes back to the queue at once and resumes
    from its last checkpoint; a server restart is not the run's fault, so that
    attempt is not counted. Any other worker (on another machine, or still alive
    here) may be training on: its lease is extended by one lease period from now,
    so it can reconnect and carry on, and if it never does the lease expires and
    the run is requeued as usual. Returns the number of runs requeued.
    """
    runs = session.scalars(select(Run).where(Run.status == "running")).all()
    now = utcnow()
    grace = now + timedelta(seconds=settings.lease_seconds)
    requeued = 0
    for run in runs:
        if not worker_process_gone(run.worker):
            lease = run.lease_expires_at
            run.lease_expires_at = grace if lease is None or lease < grace else lease
            continue
        if run.cancel_requested:
            run.status = "cancelled"
            run.finished_at = now
        else:
            run.status = "queued"
            run.attempts = max(run.attempts - 1, 0)
            requeued += 1
        run.worker = None
        run.lease_expires_at = None
        touch(session, run, now)
    session.commit()
    return requeued


def claim(
    session: Session, worker: str, settings: Settings, code_version: str | None = None
) -> Run | None:
    """Give the oldest queued run to ``worker`` (atomic), or None if none is queued.

    One ``UPDATE ... WHERE id = (oldest queued) RETURNING`` inside a BEGIN
    IMMEDIATE transaction: two claimers can never get the same run. Rows the
    previous attempt recorded after the checkpoint being resumed are dropped;
    the worker records them again.
    """
    now = utcnow()
    expire_leases(session, settings, now)
    oldest = (
        select(Run.id).where(Run.status == "queued").order_by(Run.id).limit(1).scalar_subquery()
    )
    values: dict[str, Any] = {
        "status": "running",
        "worker": worker,
        "attempts": Run.attempts + 1,
        "lease_expires_at": now + timedelta(seconds=settings.lease_seconds),
        "started_at": func.coalesce(Run.started_at, now),
        "cancel_requested": False,
        "error": None,
        "traceback": None,
        "updated_at": now,
        "rev": next_rev(session),
    }
    if code_version:
        values["code_version"] = code_version
    run_id = session.execute(
        update(Run)
        .where(Run.id == oldest, Run.status == "queued")
        .values(**values)
        .returning(Run.id)
        .execution_options(synchronize_session=False)
    ).scalar_one_or_none()
    if run_id is None:
        session.commit()  # the lease expiries
        return None
    run = session.get(Run, run_id, populate_existing=True)
    assert run is not None
    _truncate_after_checkpoint(session, run)
    session.commit()
    return run


def _truncate_after_checkpoint(session: Session, run: Run) -> None:
    """Keep what the resumed checkpoint covers (cf. ``RunFolderReporter``).

    Evaluation rows after episode ``e`` go; an epoch the checkpoint still had pending
    (the collector spreads evaluations over later cycles) may stay, and the resumed
    run sends it again with the same values: rows are upserted by epoch.
    """
    e = run.checkpoint_episode
    if e is None:
        for model in (EpisodeMetric, EvalMetric, Grid):
            session.execute(delete(model).where(model.run_id == run.id))
        run.episodes, run.env_steps, run.latest_test_success = 0, 0, None
        return
    session.execute(
        delete(EpisodeMetric).where(EpisodeMetric.run_id == run.id, EpisodeMetric.episode >= e)
    )
    session.execute(delete(EvalMetric).where(EvalMetric.run_id == run.id, EvalMetric.episode > e))
    session.execute(delete(Grid).where(Grid.run_id == run.id, Grid.episode >= e))
    run.episodes = e
    run.env_steps = int(
        session.scalar(
            select(func.max(EpisodeMetric.env_steps)).where(EpisodeMetric.run_id == run.id)
        )
        or 0
    )
    run.latest_test_success = latest_test_success(session, run.id)


def heartbeat(
    session: Session,
    run_id: int,
    worker: str,
    settings: Settings,
    env_steps: int | None = None,
    episodes: int | None = None,
) -> dict[str, Any]:
    """Extend the lease of a held run and record progress; tell the worker to stop if needed."""
    run = get_run(session, run_id)
    lost = run.status != "running" or run.worker != worker
    now = utcnow()
    if not lost:
        run.lease_expires_at = now + timedelta(seconds=settings.lease_seconds)
        if env_steps is not None:
            run.env_steps = env_steps
        if episodes is not None:
            run.episodes = episodes
        touch(session, run, now)
    lease = run.lease_expires_at.isoformat() if run.lease_expires_at and not lost else None
    cancelled = bool(run.cancel_requested or run.status == "cancelled")
    session.commit()
    return {"cancelled": cancelled, "lost": lost, "lease_expires_at": lease}


def finish(
    session: Session,
    run_id: int,
    worker: str,
    status: str,
    error: str | None,
    traceback: str | None,
) -> Run:
    """Record the outcome. A repeated identical finish (a retried request) is a no-op."""
    run = get_run(session, run_id)
    if run.status == status and run.worker == worker and run.finished_at is not None:
        return run
    run = held(session, run_id, worker)
    now = utcnow()
    run.status = status
    run.finished_at = now
    run.lease_expires_at = None
    run.error = error
    run.traceback = traceback
    touch(session, run, now)
    session.commit()
    return run
