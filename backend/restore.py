"""``ugarl db restore DIR``: a study report's ``data/`` snapshot loaded into an empty database.

The snapshot (``worker.study.source.RecordingSource``) is what a study commits as its runs
finish. On a machine that lost the study's database, restoring it gives a server on which
``ugarl study run`` submits only the runs the snapshot lacks, and whose report equals the
report rebuilt from the snapshot (``ugarl study report --from DIR``).

What comes back of each finished (``succeeded``) run: its record (id, name, tags, config,
code version, start and finish times, steps), every evaluation, the grids the report read and
the last episode (its training time and episode count); not its other episodes, other grids
or checkpoint, which a snapshot does not hold. A queued or running run comes back queued
under its id, to train from the start (its checkpoint went with the machine), so the ids a
study's notes and queue order name still mean the same runs. Failed and cancelled runs are
left out (``ugarl study run`` submits them again). Every restored run carries the tag
:data:`RESTORED_TAG`. One transaction: a refused restore writes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

from pydantic import AwareDatetime, BaseModel, ConfigDict, Field, ValidationError
from sqlalchemy import func, select, update

from backend.db import Database
from backend.dbcopy import advance_sequences, where
from backend.errors import Invalid
from backend.models import ChangeCounter, Run, Sweep, utcnow
from backend.schemas.common import Tag
from backend.storage.results import write_results
from worker.contract.config import TrainConfig
from worker.contract.fields import INT64_MAX, Count, Name, Text
from worker.contract.grids import encode_grid_values
from worker.contract.records import EpisodeRecord, EvaluationRecord, GridRecord
from worker.contract.statuses import ACTIVE_STATUSES, QUEUED, SUCCEEDED, RunStatus
from worker.study.source import CsvSource, SnapshotError

#: The tag of every restored run (the dashboard can filter them; study selection ignores it).
RESTORED_TAG = "restored"
#: The files a snapshot must hold (``episodes.csv``: snapshots from 2026-12-21 on).
SNAPSHOT_FILES = ("runs.csv", "evaluations.csv", "grids.csv", "grid_lists.csv", "episodes.csv")


class RestoreError(RuntimeError):
    """A restore the tool refuses (nothing was written)."""


@dataclass
class Restored:
    """What a restore wrote, and the runs it left for ``ugarl study run`` to submit again."""

    runs: int = 0
    evaluations: int = 0
    grids: int = 0
    episodes: int = 0
    #: Queued or running in the snapshot: queued again, to train from the start.
    requeued: list[int] = field(default_factory=list)
    #: Failed or cancelled, by status.
    left_out: dict[str, list[int]] = field(default_factory=dict)


class RunRecord(BaseModel):
    """A run row of the snapshot, checked as the API checks what it stores."""

    model_config = ConfigDict(extra="ignore")

    id: Annotated[int, Field(ge=1, le=INT64_MAX)]
    status: RunStatus
    name: Name
    tags: list[Tag] = Field(max_length=32)
    config: dict[str, Any]
    started_at: AwareDatetime | None
    finished_at: AwareDatetime | None
    env_steps: Count
    total_steps: Count
    code_version: Annotated[Text, Field(max_length=100)] | None = None
    continued_from: Annotated[int, Field(ge=1, le=INT64_MAX)] | None = None


def _invalid(run_id: Any, exc: ValidationError, prefix: str = "") -> RestoreError:
    first = exc.errors()[0]
    loc = ".".join(str(p) for p in first["loc"])
    return RestoreError(f"run {run_id}: {prefix}{loc}: {first['msg']}")


def _check(folder: Path) -> None:
    missing = [name for name in SNAPSHOT_FILES if not (folder / name).is_file()]
    if missing:
        hint = (
            " (a snapshot from before episodes.csv: write a new one with `ugarl study report`)"
            if missing == ["episodes.csv"]
            else ""
        )
        raise RestoreError(f"{folder} is not a study snapshot: no {', '.join(missing)}{hint}")


def _record(raw: dict[str, Any]) -> RunRecord:
    """The snapshot's run row, checked as the API checks a run (its status included)."""
    try:
        return RunRecord.model_validate(raw)
    except ValidationError as exc:
        raise _invalid(raw.get("id"), exc) from None


def _run(record: RunRecord, last: dict[str, Any] | None) -> Run:
    """The run as it was (``succeeded``), or queued afresh (an unfinished run)."""
    try:
        cfg = TrainConfig.model_validate(record.config)
    except ValidationError as exc:
        raise _invalid(record.id, exc, "config.") from None
    done = record.status == SUCCEEDED
    now = utcnow()
    return Run(
        id=record.id,
        name=record.name,
        tags=[*record.tags, *([] if RESTORED_TAG in record.tags else [RESTORED_TAG])],
        # As stored (validated above): the study matches runs on the config it submitted.
        config=record.config,
        task=cfg.task,
        critic=cfg.critic,
        seed=cfg.seed,
        status=SUCCEEDED if done else QUEUED,
        attempts=0,
        env_steps=record.env_steps if done else 0,
        total_steps=record.total_steps,
        episodes=0 if last is None or not done else int(last["episode"]) + 1,
        cancel_requested=False,
        code_version=record.code_version,
        # The lineage a study's registration check follows (worker.study.runs).
        continued_from=record.continued_from,
        created_at=record.started_at or now,
        started_at=record.started_at if done else None,
        finished_at=record.finished_at if done else None,
        updated_at=now,
    )


def restore_snapshot(folder: Path, database_url: str) -> Restored:
    """Load the snapshot in ``folder`` into the empty database at ``database_url``."""
    _check(folder)
    try:
        source = CsvSource(folder)
    except SnapshotError as exc:
        raise RestoreError(str(exc)) from None
    by_id: dict[int, dict[str, Any]] = {}
    for r in source.all_runs():
        if r["id"] in by_id:
            raise RestoreError(f"{folder / 'runs.csv'}: run {r['id']} appears twice")
        by_id[r["id"]] = r
    out = Restored()
    db = Database.open(database_url)
    try:
        db.migrate()
        with db.write() as session:
            for table in (Run, Sweep):
                n = session.scalar(select(func.count()).select_from(table)) or 0
                if n:
                    raise RestoreError(
                        f"target {where(database_url)} already holds {n} rows in "
                        f"{table.__tablename__}; restore into an empty database"
                    )
            for rid in sorted(by_id):
                record = _record(by_id[rid])
                if record.status in ACTIVE_STATUSES:
                    session.add(_run(record, None))
                    out.requeued.append(rid)
                    continue
                if record.status != SUCCEEDED:
                    out.left_out.setdefault(record.status, []).append(rid)
                    continue
                last = source.last_episode(rid)
                run = _run(record, last)
                session.add(run)
                session.flush()
                try:
                    counts = write_results(
                        session,
                        run,
                        episodes=[] if last is None else [EpisodeRecord.model_validate(last)],
                        evaluations=[
                            EvaluationRecord.model_validate(e) for e in source.evaluations(rid)
                        ],
                        grids=[_grid(g) for g in source.held_grids(rid)],
                    )
                except ValidationError as exc:
                    raise _invalid(rid, exc) from None
                except Invalid as exc:  # a grid whose cells do not fill its shape
                    raise RestoreError(f"run {rid}: grid: {exc.detail[0]['msg']}") from None
                out.runs += 1
                out.evaluations += counts["evaluations"]
                out.grids += counts["grids"]
                out.episodes += counts["episodes"]
            session.flush()
            # One change per restored run, in id order (what the event stream resumes from).
            restored = session.scalars(select(Run).order_by(Run.id)).all()
            for rev, run in enumerate(restored, start=1):
                run.rev = rev
            counter = update(ChangeCounter).where(ChangeCounter.id == 1)
            session.execute(counter.values(value=len(restored)))
            if db.dialect == "postgresql":
                advance_sequences(session.connection())
            session.commit()
    finally:
        db.dispose()
    return out


def _grid(g: dict[str, Any]) -> GridRecord:
    values = g["values"]
    rest = {k: v for k, v in g.items() if k != "values"}
    return GridRecord.model_validate({**rest, "values_b64": encode_grid_values(values)})
