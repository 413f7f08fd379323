"""Sweeps: a base config times a grid, stored with the runs it queued."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from backend.errors import Conflict, NotFound
from backend.models import Run, Sweep, utcnow
from backend.storage.checkpoints import remove_run_files
from backend.storage.common import changed, next_rev
from backend.storage.runs import CANCELLABLE, create_runs
from worker.contract.statuses import RUN_STATUSES


def create_sweep(
    session: Session,
    *,
    name: str | None,
    tags: list[str],
    base: dict[str, Any],
    grid: dict[str, list[Any]],
    items: Sequence[tuple[dict[str, Any], str]],
    code_version: str | None,
) -> tuple[Sweep, list[Run]]:
    """Store the sweep and queue its runs (validated configs with names) in one commit."""
    sweep = Sweep(name=name, tags=list(tags), base=base, grid=grid)
    runs = create_runs(session, items, tags, code_version, sweep=sweep)
    return sweep, runs


def get_sweep(session: Session, sweep_id: int) -> Sweep:
    """The sweep, or 404."""
    sweep = session.get(Sweep, sweep_id)
    if sweep is None:
        raise NotFound(f"sweep {sweep_id} not found")
    return sweep


def list_sweeps(session: Session) -> list[Sweep]:
    """Every sweep, newest first."""
    return list(session.scalars(select(Sweep).order_by(Sweep.id.desc())).all())


def sweep_runs(session: Session, sweep_id: int) -> list[Run]:
    """The sweep's runs, oldest first."""
    return list(session.scalars(select(Run).where(Run.sweep_id == sweep_id).order_by(Run.id)).all())


def sweep_run_ids(session: Session, sweep_id: int) -> list[int]:
    """The ids of the sweep's runs, oldest first (an unknown sweep has none)."""
    return list(session.scalars(select(Run.id).where(Run.sweep_id == sweep_id).order_by(Run.id)))


def status_counts(session: Session, sweep_ids: Sequence[int]) -> dict[int, dict[str, int]]:
    """status -> count per sweep, every status present."""
    out: dict[int, dict[str, int]] = {sid: {s: 0 for s in RUN_STATUSES} for sid in sweep_ids}
    if not sweep_ids:
        return out
    rows = session.execute(
        select(Run.sweep_id, Run.status, func.count())
        .where(Run.sweep_id.in_(sweep_ids))
        .group_by(Run.sweep_id, Run.status)
    )
    for sid, status, n in rows:
        if sid is not None:  # the query selects the sweeps' runs only
            out[sid][status] = n
    return out


def cancel_sweep(session: Session, sweep_id: int) -> list[Run]:
    """Cancel every queued or running run of a sweep."""
    get_sweep(session, sweep_id)
    runs = session.scalars(
        select(Run)
        .where(Run.sweep_id == sweep_id, Run.status.in_(sorted(CANCELLABLE)))
        .with_for_update(key_share=True)  # rows before the counter (see leases.claim)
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
        changed(session, run.id)
    session.commit()
    return list(runs)


def delete_sweep(session: Session, sweep_id: int, data_dir: Path) -> list[int]:
    """Delete a sweep and its runs; 409 while one of them runs uncancelled."""
    sweep = get_sweep(session, sweep_id)
    busy = session.scalar(
        select(func.count())
        .select_from(Run)
        .where(Run.sweep_id == sweep_id, Run.status == "running", Run.cancel_requested.is_(False))
    )
    if busy:
        raise Conflict(f"sweep {sweep_id} has {busy} running runs; cancel it first")
    ids = list(session.scalars(select(Run.id).where(Run.sweep_id == sweep_id)))
    session.delete(sweep)
    for rid in ids:
        changed(session, rid)
    session.commit()
    for rid in ids:
        remove_run_files(data_dir, rid)
    return ids
