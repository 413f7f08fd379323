"""Results: the metric and grid rows of a run, written as idempotent upserts and read back.

Rows key on (run, episode) / (run, epoch) / (run, episode), so a retried or
overlapping upload overwrites the same keys: no duplicates, nothing lost.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Generator, Iterable, Iterator, Sequence
from contextlib import AbstractContextManager, nullcontext
from datetime import timedelta
from typing import Any, Literal

import numpy as np
from sqlalchemy import select
from sqlalchemy.dialects import postgresql, sqlite
from sqlalchemy.orm import Session

from backend.db import raw_rows
from backend.errors import Invalid, NotFound
from backend.models import EpisodeMetric, EvalMetric, Grid, Run, utcnow
from backend.settings import Settings
from backend.storage.common import LeaseHolder, held, touch
from worker.contract.grids import DTYPE, decode_grid_bytes, encode_grid_bytes
from worker.contract.numbers import finite_or_none, jsonable
from worker.contract.records import EpisodeRecord, EvaluationRecord, GridRecord

GridEncoding = Literal["list", "b64"]


def latest_test_success(session: Session, run_id: int) -> float | None:
    """The test success of the run's latest evaluation epoch."""
    return session.scalar(
        select(EvalMetric.test_success)
        .where(EvalMetric.run_id == run_id)
        .order_by(EvalMetric.epoch.desc())
        .limit(1)
    )


# --- writing -------------------------------------------------------------------------


def _json(row: dict[str, Any]) -> str:
    return json.dumps(jsonable(row), separators=(",", ":"), allow_nan=False)


def _grid_values(g: GridRecord, index: int) -> bytes:
    rows, cols = g.shape
    loc: list[str | int] = ["body", "grids", index]
    if g.values_b64 is not None:
        try:
            return decode_grid_bytes(g.values_b64, g.shape)
        except ValueError as exc:
            raise Invalid.at([*loc, "values_b64"], str(exc)) from None
    if g.values is None:
        raise Invalid.at([*loc, "values"], "give values (nested list) or values_b64")
    try:
        arr = np.asarray([np.nan if v is None else v for v in _flatten(g.values)], dtype=DTYPE)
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
    holder: LeaseHolder,
    *,
    settings: Settings,
    episodes: Sequence[EpisodeRecord] = (),
    evaluations: Sequence[EvaluationRecord] = (),
    grids: Sequence[GridRecord] = (),
) -> dict[str, int]:
    """Upsert a batch of records; also extends the lease (results are a sign of life)."""
    run = held(session, holder)
    counts = write_results(session, run, episodes=episodes, evaluations=evaluations, grids=grids)
    now = utcnow()
    run.lease_expires_at = now + timedelta(seconds=settings.lease_seconds)
    touch(session, run, now)
    session.commit()
    return counts


def write_results(
    session: Session,
    run: Run,
    *,
    episodes: Sequence[EpisodeRecord] = (),
    evaluations: Sequence[EvaluationRecord] = (),
    grids: Sequence[GridRecord] = (),
) -> dict[str, int]:
    """Upsert the records' rows and the run's counters; no lease, no commit (the caller's)."""
    run_id = run.id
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
                "markers": jsonable(extra),
            }
        )
    if episodes:
        rows = [
            {
                "run_id": run_id,
                "episode": r.episode,
                "env_steps": r.env_steps,
                "success": finite_or_none(r.success),
                "return": finite_or_none(r.return_),
                "critic_loss": finite_or_none(r.critic_loss),
                "actor_loss": finite_or_none(r.actor_loss),
                "q_mean": finite_or_none(r.q_mean),
                "sigma_mean": finite_or_none(r.sigma_mean),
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
                "test_success": finite_or_none(r.test_success),
                "safe_success": finite_or_none(r.safe_success),
                "test_return": finite_or_none(r.test_return),
                "data": _json(r.model_dump()),
            }
            for r in evaluations
        ]
        _upsert(session, EvalMetric, rows, ["run_id", "epoch"])
    if grid_rows:
        _upsert(session, Grid, grid_rows, ["run_id", "episode"])

    if episodes:
        run.episodes = max(run.episodes, max(r.episode for r in episodes) + 1)
        run.env_steps = max(run.env_steps, max(r.env_steps for r in episodes))
    if evaluations:
        run.latest_test_success = latest_test_success(session, run_id)
    return {"episodes": len(episodes), "evaluations": len(evaluations), "grids": len(grid_rows)}


def _upsert(
    session: Session, model: type[Any], rows: list[dict[str, Any]], keys: list[str]
) -> None:
    """``INSERT ... ON CONFLICT (keys) DO UPDATE SET <every other column> = excluded``."""
    # When one batch repeats a key, the last row wins (as a later batch would).
    unique = list({tuple(r[k] for k in keys): r for r in rows}.values())
    dialect = postgresql if session.get_bind().dialect.name == "postgresql" else sqlite
    stmt = dialect.insert(model.__table__)
    cols = [c.name for c in model.__table__.columns if c.name not in keys]
    stmt = stmt.on_conflict_do_update(index_elements=keys, set_={c: stmt.excluded[c] for c in cols})
    session.execute(stmt, unique)


# --- reading -------------------------------------------------------------------------


#: Rows (episode or evaluation records, ~0.2-0.5 kB each) per page of a streamed read.
PAGE_ROWS = 500
#: Grid records per page (up to 256 x 256 cells each).
PAGE_GRIDS = 8

#: A streamed body: text pieces, read from the database page by page as they are taken.
Pages = Generator[str, None, None]

#: Opens a short read transaction (``Database.read``): one per page, none held between pages.
Reader = Callable[[], AbstractContextManager[Session]]


def _pages(read: Reader, sql: str, params: tuple[Any, ...], start: int) -> Iterator[list[str]]:
    """Keyset pages of ``sql`` (``key >= ?`` ... ``LIMIT ?`` selecting ``key, data``)."""
    while True:
        with read() as s:
            rows = raw_rows(s, sql, (*params, start, PAGE_ROWS))
        if rows:
            yield [data for _, data in rows]
        if len(rows) < PAGE_ROWS:
            return
        start = rows[-1][0] + 1


def _json_list(pages: Iterator[list[str]]) -> Iterator[str]:
    sep = ""
    for page in pages:
        yield sep + ",".join(page)
        sep = ","


def metrics_pages(read: Reader, run_id: int, since: int) -> Pages:
    """``{"episodes": [...], "evaluations": [...]}`` with ``episode >= since``, in order, in pages.

    The stored JSON rows are concatenated as they are (no dicts rebuilt), one
    page of rows per short read transaction: a large run is never in memory
    whole, and a slow reader holds no database snapshot.
    """
    yield '{"episodes":['
    yield from _json_list(
        _pages(
            read,
            "SELECT episode, data FROM episode_metrics WHERE run_id = ? AND episode >= ? "
            "ORDER BY episode LIMIT ?",
            (run_id,),
            since,
        )
    )
    yield '],"evaluations":['
    yield from _json_list(
        _pages(
            read,
            "SELECT epoch, data FROM eval_metrics WHERE run_id = ? AND episode >= ? "
            "AND epoch >= ? ORDER BY epoch LIMIT ?",
            (run_id, since),
            0,
        )
    )
    yield "]}"


def metrics_json(session: Session, run_id: int, since: int) -> str:
    """:func:`metrics_pages` as one string, on an open session."""
    return "".join(metrics_pages(lambda: nullcontext(session), run_id, since))


def grid_index(session: Session, run_id: int, since: int) -> list[dict[str, Any]]:
    """``[{"episode": e, "shape": [rows, cols]}, ...]`` of the run's grids from ``since``."""
    rows = session.execute(
        select(Grid.episode, Grid.rows, Grid.cols)
        .where(Grid.run_id == run_id, Grid.episode >= since)
        .order_by(Grid.episode)
    ).all()
    return [{"episode": e, "shape": [r, c]} for e, r, c in rows]


def grids_pages(read: Reader, run_id: int, since: int, encoding: GridEncoding) -> Pages:
    """``{"grids": [record, ...]}``: every grid record from episode ``since``, in pages."""
    yield '{"grids":['
    sep, start = "", since
    while True:
        with read() as s:
            grids = s.scalars(
                select(Grid)
                .where(Grid.run_id == run_id, Grid.episode >= start)
                .order_by(Grid.episode)
                .limit(PAGE_GRIDS)
            ).all()
            page = ",".join(grid_json(g, encoding) for g in grids)
        if grids:
            yield sep + page
            sep, start = ",", grids[-1].episode + 1
        if len(grids) < PAGE_GRIDS:
            break
    yield "]}"


def grids_json(session: Session, run_id: int, since: int, encoding: GridEncoding) -> str:
    """:func:`grids_pages` as one string, on an open session."""
    return "".join(grids_pages(lambda: nullcontext(session), run_id, since, encoding))


def one_grid_json(session: Session, run_id: int, episode: int, encoding: GridEncoding) -> str:
    """One grid record, or 404."""
    grid = session.get(Grid, (run_id, episode))
    if grid is None:
        raise NotFound(f"run {run_id} has no grid at episode {episode}")
    return grid_json(grid, encoding)


def grid_json(g: Grid, encoding: GridEncoding) -> str:
    """The worker's grid record as JSON: values [rows][cols], rows along y, null for NaN."""
    meta: dict[str, Any] = {
        "episode": g.episode,
        "shape": [g.rows, g.cols],
        "extent": g.extent,
        **g.markers,
    }
    if encoding == "b64":
        meta["values_b64"] = encode_grid_bytes(g.values)
        return json.dumps(meta)
    # Splice the pre-encoded values into the object (meta is never empty).
    return json.dumps(meta)[:-1] + ',"values":' + _float32_json(g.values, g.rows, g.cols) + "}"


def _float32_json(values: bytes, rows: int, cols: int) -> str:
    # numpy's float32 -> str is the shortest text that round-trips float32 ("0.1", not
    # 0.10000000149011612), half the bytes of json.dumps.
    text = np.frombuffer(values, dtype=DTYPE).reshape(rows, cols).astype(str)
    text[(text == "nan") | (text == "inf") | (text == "-inf")] = "null"
    return "[" + ",".join("[" + ",".join(row) + "]" for row in text.tolist()) + "]"
