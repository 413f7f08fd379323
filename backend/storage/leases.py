"""Leases: the worker's side of the state machine (claim, heartbeat, expiry, finish).

A running run is held by one worker until its lease expires; every call of the
holder extends it and must carry the lease token the claim gave out (only its hash
is stored), so nobody else can upload, heartbeat or finish for it. A server restart
requeues at once the runs whose holder vanished with the previous server (its own
local workers, or any local process that is gone), so remote workers keep training
through it.
"""

from __future__ import annotations

import logging
import os
import socket
from datetime import datetime, timedelta
from typing import Any

from sqlalchemy import delete, func, select, update
from sqlalchemy.orm import Session

from backend.errors import Conflict
from backend.models import EpisodeMetric, EvalMetric, Grid, Run, utcnow
from backend.settings import Settings
from backend.storage.common import LeaseHolder, check_lease, get_run, held, new_lease, touch
from backend.storage.results import latest_test_success
from worker.contract.compat import Vocabulary, unreadable
from worker.contract.protocol import clip_error

log = logging.getLogger("ugarl.backend")


def expire_leases(session: Session, settings: Settings, now: datetime | None = None) -> list[Run]:
    """Requeue running runs whose lease expired, or fail them after ``max_attempts``.

    Does not commit: callers run it inside their own transaction (claim) or
    commit it (the periodic check).
    """
    now = now or utcnow()
    # On PostgreSQL a run whose row another transaction holds (its heartbeat) is skipped.
    expired = session.scalars(
        select(Run)
        .where(Run.status == "running", Run.lease_expires_at < now)
        .with_for_update(skip_locked=True, key_share=True)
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
        _release(run)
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


def _release(run: Run) -> None:
    """No holder any more: the old lease token stops working."""
    run.worker = None
    run.lease_expires_at = None
    run.lease_hash = None
    run.lease_local = None


def recover_interrupted(session: Session, settings: Settings) -> int:
    """At server start: decide what happens to the runs a previous stop left ``running``.

    A run whose holder vanished with the previous server goes back to the queue at once
    and resumes from its last checkpoint; a server restart is not the run's fault, so
    that attempt is not counted. Vanished: a local worker of the previous server (its
    lease was given to that server's own worker pool: such a worker may still be
    flushing, but it stops with its server and its lease is not this server's), or a
    process of this machine that is gone. Any other worker (on another machine, or a
    live independent process here) may be training on: its lease is extended by one
    lease period from now, so it can reconnect and carry on, and if it never does the
    lease expires and the run is requeued as usual. Returns the number of runs requeued.
    """
    runs = session.scalars(
        select(Run).where(Run.status == "running").with_for_update(key_share=True)
    ).all()
    now = utcnow()
    grace = now + timedelta(seconds=settings.lease_seconds)
    requeued = 0
    for run in runs:
        if run.lease_local is None and not worker_process_gone(run.worker):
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
        log.warning(
            "run %s: holder %s vanished with the server -> %s", run.id, run.worker, run.status
        )
        _release(run)
        touch(session, run, now)
    session.commit()
    return requeued


def claim(
    session: Session,
    worker: str,
    settings: Settings,
    *,
    code_version: str | None = None,
    local: str | None = None,
    run_id: int | None = None,
    placement: dict[str, str | None] | None = None,
    vocabulary: Vocabulary | None = None,
) -> tuple[Run, str] | None:
    """Give the oldest queued run (or run ``run_id`` if queued) to ``worker`` (atomic) with a new
    lease token, or None. With ``vocabulary`` (what the worker reads), only a run it can read;
    ``run_id`` of one it cannot read raises :class:`Conflict`.

    SQLite: the pick and the update run inside one BEGIN IMMEDIATE transaction.
    PostgreSQL: the pick locks its row ``FOR NO KEY UPDATE SKIP LOCKED``, so concurrent
    claimers take different runs without waiting for each other. Either way two
    claimers never get the same run. The change counter is taken last (see
    ``common.get_run``: the lock order that keeps PostgreSQL writers free of
    deadlocks). Rows the previous attempt recorded after the checkpoint being resumed
    are dropped; the worker records them again. ``local`` is this server's instance id
    when the claimer is one of its own local workers (see :func:`recover_interrupted`).
    ``placement`` (``node_id``, ``node_ip``, ``task_id``) says where an executor's cluster
    runs the claimer.
    """
    now = utcnow()
    expire_leases(session, settings, now)
    token, digest = new_lease()
    if vocabulary is None:
        pick = select(Run.id).where(Run.status == "queued")
        pick = pick.order_by(Run.id).limit(1) if run_id is None else pick.where(Run.id == run_id)
        oldest = session.scalar(pick.with_for_update(skip_locked=True, key_share=True))
    else:
        oldest = _oldest_readable(session, vocabulary, run_id)
    if oldest is None:
        session.commit()  # the lease expiries
        return None
    placement = placement or {}
    values: dict[str, Any] = {
        "node_id": placement.get("node_id"),
        "node_ip": placement.get("node_ip"),
        "task_id": placement.get("task_id"),
        "status": "running",
        "worker": worker,
        "attempts": Run.attempts + 1,
        "lease_expires_at": now + timedelta(seconds=settings.lease_seconds),
        "started_at": func.coalesce(Run.started_at, now),
        "cancel_requested": False,
        "lease_hash": digest,
        "lease_local": local,
        "error": None,
        "traceback": None,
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
    touch(session, run, now)  # the counter last: its lock is held to commit
    session.commit()
    return run, token


#: The most queued runs read per query, and per claim, while looking for one a worker can read
#: (the claim holds SQLite's write lock meanwhile): past the cap the claim answers 204.
READABLE_SCAN = 100
MAX_READABLE_SCAN = 2_000


def _oldest_readable(session: Session, vocabulary: Vocabulary, run_id: int | None) -> int | None:
    """The oldest queued run (or ``run_id``) that a worker reading ``vocabulary`` can train,
    locked as :func:`claim`'s pick is; None when there is none.

    The configs are read in id order without a lock, one first (usually it is readable: the
    claim then costs what it did without the vocabulary), then more at a time up to
    ``READABLE_SCAN``; the first readable run is then locked (``SKIP LOCKED``), and one another
    claimer took in between is passed over. So the cost grows with the queued runs this worker
    cannot read ahead of the first it can, up to ``MAX_READABLE_SCAN`` of them.
    """
    after, size, seen = 0, 1, 0
    while seen < MAX_READABLE_SCAN:
        scan = select(Run.id, Run.config).where(Run.status == "queued", Run.id > after)
        if run_id is not None:
            scan = scan.where(Run.id == run_id)
        rows = session.execute(scan.order_by(Run.id).limit(size)).all()
        for rid, config in rows:
            blocked = unreadable(config, vocabulary)
            if blocked:
                if run_id is not None:
                    raise Conflict(
                        f"run {rid} sets {', '.join(blocked)}, which this worker's code does "
                        "not read; a worker of the server's code can train it"
                    )
                continue
            lock = select(Run.id).where(Run.id == rid, Run.status == "queued")
            got = session.scalar(lock.with_for_update(skip_locked=True, key_share=True))
            if got is not None:
                return got
        if len(rows) < size:
            return None
        seen += len(rows)
        after, size = rows[-1][0], min(size * 10, READABLE_SCAN)
    log.warning("no run this worker can read among the oldest %d queued", MAX_READABLE_SCAN)
    return None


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
    holder: LeaseHolder,
    *,
    settings: Settings,
    env_steps: int | None = None,
    episodes: int | None = None,
) -> dict[str, Any]:
    """Extend the lease of a held run and record progress; tell the worker to stop if needed.

    A call without the run's current lease is refused (403/409) and changes nothing.
    """
    run = get_run(session, holder.run_id, lock=True)
    check_lease(run, holder.lease)
    lost = run.status != "running" or run.worker != holder.worker
    now = utcnow()
    if not lost:
        run.lease_expires_at = now + timedelta(seconds=settings.lease_seconds)
        if env_steps is not None:
            run.env_steps = env_steps
        if episodes is not None:
            run.episodes = episodes
        touch(session, run, now)
    lease_end = run.lease_expires_at.isoformat() if run.lease_expires_at and not lost else None
    cancelled = bool(run.cancel_requested or run.status == "cancelled")
    session.commit()
    return {"cancelled": cancelled, "lost": lost, "lease_expires_at": lease_end}


def finish(
    session: Session,
    holder: LeaseHolder,
    *,
    status: str,
    error: str | None = None,
    traceback: str | None = None,
) -> Run:
    """Record the outcome. A repeated identical finish (a retried request) is a no-op.

    The run keeps the lease's hash until its next claim, so the retried finish still proves
    it; a finish without that lease is refused (403/409).
    """
    run = get_run(session, holder.run_id, lock=True)
    check_lease(run, holder.lease)
    if run.status == status and run.worker == holder.worker and run.finished_at is not None:
        session.commit()  # ends the transaction (and its write lock) before the response
        return run
    run = held(session, holder)
    now = utcnow()
    run.status = status
    run.finished_at = now
    run.lease_expires_at = None
    run.error = error
    run.traceback = traceback
    touch(session, run, now)
    session.commit()
    return run


def release(session: Session, holder: LeaseHolder) -> Run:
    """The holder stops without finishing (a signal) and gives the run back: queued now, to
    resume from its last checkpoint, instead of ``running`` until the lease expires.

    As for :func:`recover_interrupted`, a local worker stopping with its server does not
    count the attempt; any other holder's stop does (the claim counted it). A cancel that
    was requested meanwhile ends the run ``cancelled``. Refused (403/409) without the
    run's current lease; a repeated release (a retried request) finds it queued: 409.
    """
    run = held(session, holder)
    now = utcnow()
    if run.cancel_requested:
        run.status = "cancelled"
        run.finished_at = now
    else:
        run.status = "queued"
        if run.lease_local is not None:
            run.attempts = max(run.attempts - 1, 0)
    log.info("run %s: released by %s -> %s", run.id, holder.worker, run.status)
    _release(run)
    touch(session, run, now)
    session.commit()
    return run


def end_stopped_task(session: Session, run_id: int, task_id: str) -> Run | None:
    """An executor's task that held ``run_id`` is gone after a cancel: the run ends ``cancelled``.

    Only a run still ``running`` under that task with a cancel requested changes; a run the
    task finished itself, or one another claimer holds by now, is left as it is.
    """
    run = session.get(Run, run_id)
    if run is None or run.status != "running" or run.task_id != task_id or not run.cancel_requested:
        session.commit()
        return None
    now = utcnow()
    run.status = "cancelled"
    run.finished_at = now
    run.lease_expires_at = None
    run.lease_hash = None  # the task is gone: its lease ends with it
    touch(session, run, now)
    session.commit()
    return run


def fail_unclaimed(session: Session, run_id: int, error: str) -> Run | None:
    """Fail a queued run whose executor tasks keep dying before they can claim it."""
    run = session.get(Run, run_id)
    if run is None or run.status != "queued":
        session.commit()
        return None
    now = utcnow()
    run.status = "failed"
    run.finished_at = now
    run.error = clip_error(error)
    touch(session, run, now)
    session.commit()
    return run
