"""The run lifecycle and the metric store: every database write of the service.

Functions take a write session (its transaction began with BEGIN IMMEDIATE, so
each function body is serialised against every other writer) and commit before
returning. State machine::

    queued --claim--> running --finish--> succeeded | failed | cancelled
       ^                 |  lease expired: attempts < max -> queued, else failed
       |                 |  cancel -> cancel_requested (worker stops, finishes)
       +--retry-- failed | cancelled
"""

from __future__ import annotations

import json
import logging
import math
import os
import shutil
import socket
import uuid
from base64 import b64decode
from binascii import Error as BinasciiError
from collections.abc import Iterable, Sequence
from datetime import datetime, timedelta
from pathlib import Path
from typing import Any

import numpy as np
from sqlalchemy import delete, func, select, update
from sqlalchemy.dialects.sqlite import insert
from sqlalchemy.orm import Session

from backend.errors import Conflict, Invalid, NotFound
from backend.models import (
    RUN_STATUSES,
    ChangeCounter,
    EpisodeMetric,
    EvalMetric,
    Grid,
    Run,
    Sweep,
    utcnow,
)
from backend.schemas import EpisodeRecord, EvaluationRecord, GridRecord, finite_or_none
from backend.settings import Settings

log = logging.getLogger("ugarl.backend")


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
    run = session.get(Run, run_id)
    if run is None:
        raise NotFound(f"run {run_id} not found")
    return run


# --- creating and listing ------------------------------------------------


def create_runs(
    session: Session,
    items: Sequence[tuple[dict[str, Any], str]],
    tags: list[str],
    code_version: str | None,
    sweep: Sweep | None = None,
) -> list[Run]:
    """Queue one run per (validated config, name); commits."""
    if sweep is not None:
        session.add(sweep)
    rev = next_rev(session)
    now = utcnow()
    runs = [
        Run(
            sweep=sweep,
            name=name,
            tags=list(tags),
            config=cfg,
            task=cfg["task"],
            critic=cfg["critic"],
            seed=cfg["seed"],
            status="queued",
            attempts=0,
            env_steps=0,
            total_steps=cfg["steps"],
            episodes=0,
            cancel_requested=False,
            code_version=code_version,
            created_at=now,
            updated_at=now,
            rev=rev,
        )
        for cfg, name in items
    ]
    session.add_all(runs)
    session.commit()
    return runs


def list_runs(
    session: Session,
    *,
    status: Sequence[str] = (),
    task: str | None = None,
    critic: str | None = None,
    sweep_id: int | None = None,
    tag: str | None = None,
    q: str | None = None,
    limit: int = 50,
    offset: int = 0,
) -> tuple[list[Run], int]:
    """Runs matching every given filter, newest first, and the total count."""
    query = select(Run)
    if status:
        query = query.where(Run.status.in_(status))
    if task:
        query = query.where(Run.task == task)
    if critic:
        query = query.where(Run.critic == critic)
    if sweep_id is not None:
        query = query.where(Run.sweep_id == sweep_id)
    if tag:
        tags = func.json_each(Run.tags).table_valued("value")
        query = query.where(select(tags.c.value).where(tags.c.value == tag).exists())
    if q:
        query = query.where(Run.name.contains(q, autoescape=True))
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    runs = session.scalars(query.order_by(Run.id.desc()).limit(limit).offset(offset)).all()
    return list(runs), int(total)


# --- user actions --------------------------------------------------------------


def cancel_run(session: Session, run_id: int) -> Run:
    """Queued -> cancelled now; running -> ``cancel_requested`` (the worker stops)."""
    run = get_run(session, run_id)
    now = utcnow()
    if run.status == "queued":
        run.status = "cancelled"
        run.finished_at = now
    elif run.status == "running":
        run.cancel_requested = True
    else:
        raise Conflict(
            f"run {run_id} is {run.status}; only queued or running runs can be cancelled"
        )
    touch(session, run, now)
    session.commit()
    return run


def retry_run(session: Session, run_id: int) -> Run:
    """Failed or cancelled -> queued with fresh attempts; rows and checkpoint are kept."""
    run = get_run(session, run_id)
    if run.status not in ("failed", "cancelled"):
        raise Conflict(
            f"run {run_id} is {run.status}; only failed or cancelled runs can be retried"
        )
    run.status = "queued"
    run.attempts = 0
    run.error = run.traceback = None
    run.worker = None
    run.lease_expires_at = None
    run.cancel_requested = False
    run.finished_at = None
    touch(session, run)
    session.commit()
    return run


def delete_run(session: Session, run_id: int, data_dir: Path) -> None:
    """Delete a run, its rows and its checkpoints; 409 while it runs (cancel first)."""
    run = get_run(session, run_id)
    if run.status == "running" and not run.cancel_requested:
        raise Conflict(f"run {run_id} is running; cancel it first")
    session.delete(run)
    session.commit()
    remove_run_files(data_dir, run_id)


def remove_run_files(data_dir: Path, run_id: int) -> None:
    shutil.rmtree(run_dir(data_dir, run_id), ignore_errors=True)


def delete_sweep(session: Session, sweep_id: int, data_dir: Path) -> list[int]:
    """Delete a sweep and its runs; 409 while one of them runs uncancelled."""
    sweep = session.get(Sweep, sweep_id)
    if sweep is None:
        raise NotFound(f"sweep {sweep_id} not found")
    busy = session.scalar(
        select(func.count())
        .select_from(Run)
        .where(Run.sweep_id == sweep_id, Run.status == "running", Run.cancel_requested.is_(False))
    )
    if busy:
        raise Conflict(f"sweep {sweep_id} has {busy} running runs; cancel it first")
    ids = list(session.scalars(select(Run.id).where(Run.sweep_id == sweep_id)))
    session.delete(sweep)
    session.commit()
    for rid in ids:
        remove_run_files(data_dir, rid)
    return ids


def cancel_sweep(session: Session, sweep_id: int) -> list[Run]:
    """Cancel every queued or running run of a sweep."""
    if session.get(Sweep, sweep_id) is None:
        raise NotFound(f"sweep {sweep_id} not found")
    runs = session.scalars(
        select(Run).where(Run.sweep_id == sweep_id, Run.status.in_(("queued", "running")))
    ).all()
    now = utcnow()
    rev = next_rev(session)
    for run in runs:
        if run.status == "queued":
            run.status = "cancelled"
            run.finished_at = now
        else:
            run.cancel_requested = True
        run.rev, run.updated_at = rev, now
    session.commit()
    return list(runs)


# --- leases ------------------------------------------------------------------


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

    Workers name themselves ``host:pid`` (``worker.runner.worker_id``). A worker on
    another host, a live process here, or a name of another form is not known to be
    gone: its lease decides.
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
    (``worker.collector`` spreads evaluations over later cycles) may stay, and the resumed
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
    run.latest_test_success = _latest_test_success(session, run.id)


def _latest_test_success(session: Session, run_id: int) -> float | None:
    return session.scalar(
        select(EvalMetric.test_success)
        .where(EvalMetric.run_id == run_id)
        .order_by(EvalMetric.epoch.desc())
        .limit(1)
    )


def _held(session: Session, run_id: int, worker: str) -> Run:
    """The run if ``worker`` holds its lease, else 409 (the lease went elsewhere)."""
    run = get_run(session, run_id)
    if run.status != "running" or run.worker != worker:
        raise Conflict(
            f"run {run_id} is not held by worker {worker!r} (status {run.status}, "
            f"worker {run.worker!r}); stop working on it"
        )
    return run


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
    run = _held(session, run_id, worker)
    now = utcnow()
    run.status = status
    run.finished_at = now
    run.lease_expires_at = None
    run.error = error
    run.traceback = traceback
    touch(session, run, now)
    session.commit()
    return run


# --- results ---------------------------------------------------------------------


def _json(row: dict[str, Any]) -> str:
    return json.dumps(finite_or_none(row), separators=(",", ":"), allow_nan=False)


def _num(value: float | None) -> float | None:
    return value if value is None or math.isfinite(value) else None


def _grid_values(g: GridRecord, index: int) -> bytes:
    rows, cols = g.shape
    loc = ["body", "grids", index]
    if g.values_b64 is not None:
        try:
            raw = b64decode(g.values_b64, validate=True)
        except (BinasciiError, ValueError):
            raise Invalid.at([*loc, "values_b64"], "not valid base64") from None
        if len(raw) != rows * cols * 4:
            raise Invalid.at(
                [*loc, "values_b64"],
                f"{len(raw)} bytes, expected {rows}x{cols} float32 = {rows * cols * 4}",
            )
        return raw
    if g.values is None:
        raise Invalid.at([*loc, "values"], "give values (nested list) or values_b64")
    try:
        arr = np.asarray([np.nan if v is None else v for v in _flatten(g.values)], dtype="<f4")
    except (TypeError, ValueError):
        raise Invalid.at([*loc, "values"], "values must be numbers") from None
    if arr.size != rows * cols:
        raise Invalid.at([*loc, "values"], f"{arr.size} values, expected {rows}x{cols}")
    return arr.tobytes()


def _flatten(values: Iterable[Any]) -> Iterable[Any]:
    for v in values:
        if isinstance(v, list):
            yield from v
        else:
            yield v


def upload_results(
    session: Session,
    run_id: int,
    worker: str,
    settings: Settings,
    episodes: Sequence[EpisodeRecord],
    evaluations: Sequence[EvaluationRecord],
    grids: Sequence[GridRecord],
) -> dict[str, int]:
    """Upsert a batch of records keyed by (run, episode) / (run, epoch) / (run, episode).

    A retried or overlapping batch overwrites the same keys: no duplicates, and
    nothing is lost. Also extends the lease (results are a sign of life).
    """
    run = _held(session, run_id, worker)
    grid_rows = []
    for i, g in enumerate(grids):
        values = _grid_values(g, i)
        extra = g.model_dump(exclude={"episode", "shape", "extent", "values", "values_b64"})
        grid_rows.append(
            {
                "run_id": run_id,
                "episode": g.episode,
                "rows": g.shape[0],
                "cols": g.shape[1],
                "extent": list(g.extent),
                "values": values,
                "markers": finite_or_none(extra),
            }
        )
    if episodes:
        rows = [
            {
                "run_id": run_id,
                "episode": r.episode,
                "env_steps": r.env_steps,
                "success": _num(r.success),
                "return": _num(r.return_),
                "critic_loss": _num(r.critic_loss),
                "actor_loss": _num(r.actor_loss),
                "q_mean": _num(r.q_mean),
                "sigma_mean": _num(r.sigma_mean),
                "collisions": r.collisions,
                "data": _json(r.model_dump(by_alias=True)),
            }
            for r in episodes
        ]
        _upsert(session, EpisodeMetric, rows, ["run_id", "episode"])
    if evaluations:
        rows = [
            {
                "run_id": run_id,
                "epoch": r.epoch,
                "episode": r.episode,
                "env_steps": r.env_steps,
                "test_success": _num(r.test_success),
                "safe_success": _num(r.safe_success),
                "test_return": _num(r.test_return),
                "data": _json(r.model_dump()),
            }
            for r in evaluations
        ]
        _upsert(session, EvalMetric, rows, ["run_id", "epoch"])
    if grid_rows:
        _upsert(session, Grid, grid_rows, ["run_id", "episode"])

    now = utcnow()
    if episodes:
        run.episodes = max(run.episodes, max(r.episode for r in episodes) + 1)
        run.env_steps = max(run.env_steps, max(r.env_steps for r in episodes))
    if evaluations:
        run.latest_test_success = _latest_test_success(session, run_id)
    run.lease_expires_at = now + timedelta(seconds=settings.lease_seconds)
    touch(session, run, now)
    session.commit()
    return {"episodes": len(episodes), "evaluations": len(evaluations), "grids": len(grid_rows)}


def _upsert(
    session: Session, model: type[Any], rows: list[dict[str, Any]], keys: list[str]
) -> None:
    """``INSERT ... ON CONFLICT (keys) DO UPDATE SET <every other column> = excluded``."""
    # When one batch repeats a key, the last row wins (as a later batch would).
    unique = list({tuple(r[k] for k in keys): r for r in rows}.values())
    stmt = insert(model.__table__)
    cols = [c.name for c in model.__table__.columns if c.name not in keys]
    stmt = stmt.on_conflict_do_update(index_elements=keys, set_={c: stmt.excluded[c] for c in cols})
    session.execute(stmt, unique)


# --- checkpoints -------------------------------------------------------------------


def run_dir(data_dir: Path, run_id: int) -> Path:
    return data_dir / f"run-{int(run_id)}"


def safe_path(data_dir: Path, relative: str) -> Path | None:
    """``data_dir / relative`` if it stays inside ``data_dir`` (else None)."""
    root = data_dir.resolve()
    path = (root / relative).resolve()
    return path if path.is_relative_to(root) and path != root else None


def check_checkpoint_upload(
    session: Session, run_id: int, worker: str | None, episode: int
) -> None:
    """Refuse an upload before its body is stored: the run must be running (held)."""
    run = get_run(session, run_id)
    if run.status != "running" or (worker is not None and run.worker != worker):
        raise Conflict(f"run {run_id} is not running for worker {worker!r}")
    if run.checkpoint_episode is not None and episode < run.checkpoint_episode:
        raise Conflict(
            f"checkpoint for episode {episode} is older than the stored one "
            f"({run.checkpoint_episode})"
        )


def store_checkpoint(
    session: Session, data_dir: Path, run_id: int, worker: str | None, episode: int, upload: Path
) -> dict[str, Any]:
    """Move an uploaded file into place under a server-generated name and record it."""
    check_checkpoint_upload(session, run_id, worker, episode)
    run = get_run(session, run_id)
    relative = f"{run_dir(Path(), run_id).name}/ckpt-{episode:09d}-{uuid.uuid4().hex[:12]}.bin"
    final = data_dir / relative
    final.parent.mkdir(parents=True, exist_ok=True)
    upload.replace(final)
    old = run.checkpoint_path
    run.checkpoint_path = relative
    run.checkpoint_episode = episode
    touch(session, run)
    try:
        session.commit()
    except Exception:
        final.unlink(missing_ok=True)
        raise
    if old and old != relative and (old_path := safe_path(data_dir, old)) is not None:
        old_path.unlink(missing_ok=True)
    return {"episode": episode, "bytes": final.stat().st_size}


def status_counts(session: Session, sweep_ids: Sequence[int]) -> dict[int, dict[str, int]]:
    """status -> count per sweep, every status present."""
    out = {sid: dict.fromkeys(RUN_STATUSES, 0) for sid in sweep_ids}
    if not sweep_ids:
        return out
    rows = session.execute(
        select(Run.sweep_id, Run.status, func.count())
        .where(Run.sweep_id.in_(sweep_ids))
        .group_by(Run.sweep_id, Run.status)
    )
    for sid, status, n in rows:
        out[sid][status] = n
    return out
