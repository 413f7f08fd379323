"""Runs: create, list, cancel, retry, continue and delete; the user's side of the state machine."""

from __future__ import annotations

import os
import shutil
import uuid
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from sqlalchemy import delete, func, insert, literal, select
from sqlalchemy.orm import Session

from backend.errors import Conflict, Invalid
from backend.models import EpisodeMetric, EvalMetric, Grid, Run, Sweep, utcnow
from backend.storage.checkpoints import checkpoint_problem, remove_run_files, run_dir, safe_path
from backend.storage.common import changed, get_run, has_tag, next_rev, touch
from backend.storage.recordings import recording_name, recordings
from worker.contract.config import TrainConfig
from worker.contract.naming import continued_name
from worker.contract.statuses import ACTIVE_STATUSES, RETRYABLE_STATUSES, SUCCEEDED

#: Statuses from which ``cancel_run`` / ``retry_run`` move a run.
CANCELLABLE: frozenset[str] = ACTIVE_STATUSES
RETRYABLE: frozenset[str] = RETRYABLE_STATUSES


def _queued(
    cfg: dict[str, Any], name: str, tags: list[str], code_version: str | None, **fields: Any
) -> Run:
    """A new queued run of a validated config (``fields``: any column to set besides)."""
    now = utcnow()
    values: dict[str, Any] = {
        "name": name,
        "tags": list(tags),
        "config": cfg,
        "task": cfg["task"],
        "critic": cfg["critic"],
        "seed": cfg["seed"],
        "status": "queued",
        "attempts": 0,
        "env_steps": 0,
        "total_steps": cfg["steps"],
        "episodes": 0,
        "cancel_requested": False,
        "code_version": code_version,
        "created_at": now,
        "updated_at": now,
    }
    return Run(**{**values, **fields})


def create_runs(
    session: Session,
    items: Sequence[tuple[dict[str, Any], str]],
    tags: list[str],
    code_version: str | None,
    sweep: Sweep | None = None,
) -> list[Run]:
    """Queue one run per (validated config, name); commits."""
    runs = _add_runs(session, items, tags, code_version, sweep)
    session.commit()
    return runs


def _add_runs(
    session: Session,
    items: Sequence[tuple[dict[str, Any], str]],
    tags: list[str],
    code_version: str | None,
    sweep: Sweep | None = None,
) -> list[Run]:
    """:func:`create_runs` without the commit."""
    if sweep is not None:
        session.add(sweep)
    rev = next_rev(session)
    runs = [_queued(cfg, name, tags, code_version, sweep=sweep, rev=rev) for cfg, name in items]
    session.add_all(runs)
    return runs


@dataclass(frozen=True)
class QueueBatch:
    """Runs to queue with the same tags: new ones (validated config, name) and continuations
    (a succeeded source run's id, the validated config with the larger budget)."""

    tags: list[str]
    new: Sequence[tuple[dict[str, Any], str]] = ()
    continues: Sequence[tuple[int, dict[str, Any]]] = ()


def queue_batches(
    session: Session, batches: Sequence[QueueBatch], *, data_dir: Path, code_version: str | None
) -> list[Run]:
    """Queue every batch in one transaction, all or nothing (a study launch): each batch's new
    runs, then its continuations (as :func:`continue_run`). A refusal of any of them (409,
    422) rolls back everything and removes the files copied for the continuations so far.
    """
    created: list[Run] = []
    copied: list[int] = []  # the continuations' ids: their folders hold copied files
    try:
        # The sources' rows first, in id order: a writer locks runs before the change
        # counter (``common.get_run``), and every batch below takes the counter.
        for run_id in sorted({rid for batch in batches for rid, _ in batch.continues}):
            get_run(session, run_id, lock=True)
        for batch in batches:
            if batch.new:
                created += _add_runs(session, batch.new, batch.tags, code_version)
            for run_id, cfg in batch.continues:
                run = _add_continued(session, run_id, cfg, None, batch.tags, data_dir, code_version)
                copied.append(run.id)
                created.append(run)
        session.commit()
    except BaseException:
        session.rollback()
        for made in copied:
            remove_run_files(data_dir, made)
        raise
    return created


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
        query = query.where(has_tag(session, tag))
    if q:
        query = query.where(Run.name.contains(q, autoescape=True))
    total = session.scalar(select(func.count()).select_from(query.subquery())) or 0
    runs = session.scalars(query.order_by(Run.id.desc()).limit(limit).offset(offset)).all()
    return list(runs), int(total)


def cancel_run(session: Session, run_id: int) -> Run:
    """Queued -> cancelled now; running -> ``cancel_requested`` (the worker stops)."""
    run = get_run(session, run_id, lock=True)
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


def retry_run(session: Session, run_id: int, data_dir: Path, start: str = "checkpoint") -> Run:
    """Failed or cancelled -> queued with fresh attempts.

    ``start="checkpoint"`` keeps the rows and resumes from the stored checkpoint; 409
    (nothing changes) when that file is missing or does not match its recorded size and
    checksum. ``start="scratch"`` deletes the run's rows and checkpoint first.
    """
    run = get_run(session, run_id, lock=True)
    if run.status not in RETRYABLE:
        raise Conflict(
            f"run {run_id} is {run.status}; only failed or cancelled runs can be retried"
        )
    if start == "checkpoint" and (problem := checkpoint_problem(run, data_dir)) is not None:
        raise Conflict(f"run {run_id}: {problem}; retry it from scratch")
    scratch = start == "scratch"
    if scratch:
        for model in (EpisodeMetric, EvalMetric, Grid):
            session.execute(delete(model).where(model.run_id == run.id))
        run.checkpoint_path = run.checkpoint_episode = None
        run.checkpoint_bytes = run.checkpoint_sha256 = None
        run.episodes = run.env_steps = 0
        run.latest_test_success = None
        run.started_at = None
    run.status = "queued"
    run.attempts = 0
    run.error = run.traceback = None
    run.worker = None
    run.lease_expires_at = None
    run.lease_hash = run.lease_local = None
    run.cancel_requested = False
    run.finished_at = None
    touch(session, run)
    session.commit()
    if scratch:
        remove_run_files(data_dir, run_id)
    return run


def update_run(
    session: Session, run_id: int, name: str | None = None, tags: list[str] | None = None
) -> Run:
    """Rename and/or retag a run in any state (a study counts a run by its tag and config)."""
    run = get_run(session, run_id, lock=True)
    if name is not None:
        run.name = name
    if tags is not None:
        run.tags = list(tags)
    touch(session, run)
    session.commit()
    return run


def continue_run(
    session: Session,
    run_id: int,
    *,
    config: dict[str, Any],
    name: str | None,
    tags: list[str],
    data_dir: Path,
    code_version: str | None,
) -> Run:
    """A new queued run that trains on from a succeeded run's final checkpoint to a larger
    budget (``config``: the source's with only ``steps`` raised, validated by the caller;
    409 naming the fields if anything else differs). ``name`` None: the source's name with
    the new budget (``naming.continued_name``).

    The source stays as it is (a study keeps the run it asked for). The new run starts
    with copies of the source's rows and of the checkpoint and recording they end at, so
    its worker resumes exactly where the source stopped: since training is deterministic
    and only the budget differs, its rows are those of a run trained to ``steps`` at once
    (``tests/e2e/test_continue.py``). 409 when the source is not succeeded, or has no
    intact checkpoint; 422 (``body.steps``) when the budget is not larger.
    """
    run = _add_continued(session, run_id, config, name, tags, data_dir, code_version)
    try:
        session.commit()
    except BaseException:
        session.rollback()
        remove_run_files(data_dir, run.id)
        raise
    return run


def _add_continued(
    session: Session,
    run_id: int,
    config: dict[str, Any],
    name: str | None,
    tags: list[str],
    data_dir: Path,
    code_version: str | None,
) -> Run:
    """:func:`continue_run` without the commit: the new run's files are in place (removed
    again if this raises), its rows are the transaction's."""
    src = get_run(session, run_id, lock=True)
    if src.status != SUCCEEDED:
        raise Conflict(
            f"run {run_id} is {src.status}; only succeeded runs can be continued "
            "(retry a failed or cancelled one)"
        )
    mine = TrainConfig.model_validate(src.config).model_dump(mode="json")
    if changed := sorted(k for k in mine if k != "steps" and config.get(k) != mine[k]):
        raise Conflict(
            f"run {run_id} cannot be continued with another config (changed: "
            f"{', '.join(changed)}); only steps may change"
        )
    if config["steps"] <= src.config["steps"]:
        raise Invalid.at(
            ["body", "steps"],
            f"{config['steps']} steps is not more than run {run_id}'s {src.config['steps']}",
        )
    if src.checkpoint_path is None or src.checkpoint_episode is None:
        raise Conflict(f"run {run_id} has no checkpoint to continue from")
    if (problem := checkpoint_problem(src, data_dir)) is not None:
        raise Conflict(f"run {run_id}: {problem}")
    source_file = safe_path(data_dir, src.checkpoint_path)
    assert source_file is not None  # checkpoint_problem checked it
    run = _queued(
        config,
        name or continued_name(src.name, config["seed"], config["steps"]),
        tags,
        code_version,
        env_steps=src.env_steps,
        episodes=src.episodes,
        latest_test_success=src.latest_test_success,
        continued_from=src.id,
        checkpoint_episode=src.checkpoint_episode,
        checkpoint_bytes=src.checkpoint_bytes,
        checkpoint_sha256=src.checkpoint_sha256,
    )
    session.add(run)
    session.flush()  # the new id names its folder
    for model in (EpisodeMetric, EvalMetric, Grid):
        columns = [c for c in model.__table__.columns if c.name != "run_id"]
        # Every row: the claim keeps what the checkpoint covers, as for any resumed run.
        rows = select(literal(run.id), *columns).where(model.run_id == src.id)
        session.execute(insert(model).from_select(["run_id", *(c.name for c in columns)], rows))
    folder = run_dir(data_dir, run.id)
    folder.mkdir(parents=True, exist_ok=True)
    relative = f"{folder.name}/ckpt-{src.checkpoint_episode:09d}-{uuid.uuid4().hex[:12]}.bin"
    run.checkpoint_path = relative
    try:
        _link_or_copy(source_file, data_dir / relative)
        if (rec := recordings(data_dir, src.id).get(src.checkpoint_episode)) is not None:
            _link_or_copy(rec, folder / recording_name(src.checkpoint_episode))
        touch(session, run)  # the change counter last (see common.get_run)
    except BaseException:
        remove_run_files(data_dir, run.id)
        raise
    return run


def _link_or_copy(source: Path, target: Path) -> None:
    """A hard link (stored files are replaced, never written in place), else a copy."""
    try:
        os.link(source, target)
    except OSError:
        shutil.copyfile(source, target)


def delete_run(session: Session, run_id: int, data_dir: Path) -> None:
    """Delete a run, its rows and its checkpoints; 409 while it runs (cancel first)."""
    run = get_run(session, run_id, lock=True)
    if run.status == "running" and not run.cancel_requested:
        raise Conflict(f"run {run_id} is running; cancel it first")
    session.delete(run)
    changed(session, run_id)
    session.commit()
    remove_run_files(data_dir, run_id)
