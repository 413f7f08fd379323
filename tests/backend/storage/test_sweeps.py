"""Sweeps with their runs: counts, cancel, delete and the CSV export."""

from __future__ import annotations

import csv
import io

import pytest

from backend.db import Database
from backend.errors import Conflict, NotFound
from backend.models import Run
from backend.settings import Settings
from backend.storage import export, leases, results, sweeps
from backend.storage.common import LeaseHolder
from tests.support.records import episode_row
from worker.contract.naming import run_name
from worker.contract.records import EpisodeRecord

from .conftest import config


def _sweep(db: Database, n: int = 3) -> tuple[int, list[int]]:
    points = [{"seed": seed, "dropout": 0.1 * (1 + seed % 2)} for seed in range(n)]
    items = [(cfg := config(**p), run_name(cfg, p, "abl")) for p in points]
    with db.write() as s:
        sweep, created = sweeps.create_sweep(
            s,
            name="abl",
            tags=["t"],
            base={"steps": 500},
            grid={"seed": list(range(n)), "dropout": [0.1, 0.2]},
            items=items,
            code_version=None,
        )
        return sweep.id, [r.id for r in created]


def test_create_counts_and_lists(db: Database) -> None:
    sid, ids = _sweep(db)
    other, _ = _sweep(db, 1)
    with db.read() as s:
        assert [r.id for r in sweeps.sweep_runs(s, sid)] == ids
        assert sweeps.sweep_run_ids(s, sid) == ids
        assert [x.id for x in sweeps.list_sweeps(s)] == [other, sid]
        counts = sweeps.status_counts(s, [sid, other])
        assert counts[sid] == {
            "queued": 3,
            "running": 0,
            "succeeded": 0,
            "failed": 0,
            "cancelled": 0,
        }
        assert sweeps.sweep_runs(s, sid)[0].name == "abl/dropout=0.1/s0"
        with pytest.raises(NotFound):
            sweeps.get_sweep(s, 999)


def test_cancel_and_delete(db: Database, settings: Settings) -> None:
    sid, ids = _sweep(db)
    with db.write() as s:
        leases.claim(s, "w:1", settings)  # ids[0] runs
    with db.write() as s, pytest.raises(Conflict, match="1 running runs"):
        sweeps.delete_sweep(s, sid, settings.data_dir)
    with db.write() as s:
        cancelled = sweeps.cancel_sweep(s, sid)
        assert {r.id: (r.status, r.cancel_requested) for r in cancelled} == {
            ids[0]: ("running", True),
            ids[1]: ("cancelled", False),
            ids[2]: ("cancelled", False),
        }
    with db.write() as s:
        assert sorted(sweeps.delete_sweep(s, sid, settings.data_dir)) == ids
    with db.read() as s:
        assert s.query(Run).count() == 0


@pytest.mark.slow
def test_sweep_csv_prefixes_rows_with_the_grid_fields(db: Database, settings: Settings) -> None:
    sid, ids = _sweep(db, 2)
    for rid in ids:
        with db.write() as s:
            _, lease = leases.claim(s, f"w:{rid}", settings)  # type: ignore[misc]
        with db.write() as s:
            rows = [EpisodeRecord.model_validate(episode_row(e)) for e in range(2)]
            results.upload_results(
                s, LeaseHolder(rid, lease, f"w:{rid}"), settings=settings, episodes=rows
            )
    with db.read() as s:
        table = list(csv.DictReader(io.StringIO(export.sweep_csv(s, sid, "episodes"))))
        assert export.sweep_csv(s, sid, "evaluations").strip() == ""  # no rows, no columns
    assert [(r["run_id"], r["seed"], r["dropout"], r["episode"]) for r in table] == [
        (str(ids[0]), "0", "0.1", "0"),
        (str(ids[0]), "0", "0.1", "1"),
        (str(ids[1]), "1", "0.2", "0"),
        (str(ids[1]), "1", "0.2", "1"),
    ]
    assert table[0]["initial_pos"] == "[1.3, 0.75, 0.42]"  # lists as JSON
