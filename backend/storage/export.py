"""CSV export of metric rows: one run's, or a sweep's with the grid's fields as columns."""

from __future__ import annotations

import csv
import io
import json
from typing import Any, Literal

from sqlalchemy.orm import Session

from backend.db import raw_rows
from backend.storage.common import require_run
from backend.storage.sweeps import get_sweep, sweep_runs

Kind = Literal["episodes", "evaluations"]


def _csv_rows(rows: list[tuple[int, str]], prefix: dict[int, dict[str, Any]]) -> str:
    """CSV with the union of the records' keys (lists as JSON), after ``prefix`` columns."""
    records = [(rid, json.loads(data)) for rid, data in rows]
    keys: dict[str, None] = {}
    for rid, _ in records:
        keys.update(dict.fromkeys(prefix.get(rid, {})))
    for _, rec in records:
        keys.update(dict.fromkeys(rec))
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(keys)
    for rid, rec in records:
        row = {**prefix.get(rid, {}), **rec}
        writer.writerow(
            ""
            if row.get(k) is None
            else json.dumps(row[k])
            if isinstance(row[k], list | dict)
            else row[k]
            for k in keys
        )
    return out.getvalue()


def metrics_csv(
    session: Session, run_ids: list[int], kind: Kind, prefix: dict[int, dict[str, Any]]
) -> str:
    """The runs' episode (or evaluation) rows as CSV, each row after its run's ``prefix``."""
    if not run_ids:
        return _csv_rows([], prefix)
    table, order = (
        ("episode_metrics", "episode") if kind == "episodes" else ("eval_metrics", "epoch")
    )
    marks = ",".join("?" * len(run_ids))
    rows = raw_rows(
        session,
        f"SELECT run_id, data FROM {table} WHERE run_id IN ({marks}) ORDER BY run_id, {order}",
        tuple(run_ids),
    )
    return _csv_rows(rows, prefix)


def run_csv(session: Session, run_id: int, kind: Kind) -> str:
    """One run's rows (404 for an unknown run)."""
    require_run(session, run_id)
    return metrics_csv(session, [run_id], kind, {})


def sweep_csv(session: Session, sweep_id: int, kind: Kind) -> str:
    """Every run's rows, prefixed with run id, name, seed and the grid's fields."""
    sweep = get_sweep(session, sweep_id)
    runs = sweep_runs(session, sweep_id)
    fields = [k for k in sweep.grid if k != "seed"]
    prefix = {
        r.id: {
            "run_id": r.id,
            "run_name": r.name,
            "seed": r.seed,
            **{k: r.config.get(k) for k in fields},
        }
        for r in runs
    }
    return metrics_csv(session, [r.id for r in runs], kind, prefix)
