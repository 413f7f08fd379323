"""``ugarl db copy``: a SQLite database with finished runs arrives in PostgreSQL row for row."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from alembic import command
from sqlalchemy import select

from backend.db import Database, alembic_config
from backend.dbcopy import TABLES, CopyError, copy_database
from backend.models import ChangeCounter, Run
from tests.support.postgres import PostgresCluster
from tests.support.records import TINY, episode_row, eval_row
from tests.support.server import REPO, LiveServer, ugarl_command
from worker.contract.grids import encode_grid_values

pytestmark = pytest.mark.single_store  # picks its own databases: SQLite and PostgreSQL


def _fill(api: httpx.Client) -> None:
    """A sweep and loose runs: finished with rows, grids and checkpoints; queued; cancelled."""
    sweep = api.post(
        "/sweeps",
        json={"name": "dropout", "base": TINY, "grid": {"dropout": [0.05, 0.1]}, "tags": ["s"]},
    )
    assert sweep.status_code == 201, sweep.text
    loose = api.post("/runs", json={"config": TINY, "seeds": [0, 1, 2], "tags": ["loose", "x"]})
    assert loose.status_code == 201, loose.text
    grid = np.arange(12, dtype=np.float32).reshape(3, 4) / 7
    for n in range(3):
        run = api.post("/worker/claim", json={"worker": f"w{n}"}).json()["run"]
        rid = run["id"]
        body = {
            "worker": f"w{n}",
            "episodes": [episode_row(e, extra=[n, None]) for e in range(40)],
            "evaluations": [eval_row(k, 10 * k + 9, 500 * (k + 1), 0.25 * k) for k in range(4)],
            "grids": [
                {
                    "episode": e,
                    "shape": [3, 4],
                    "extent": [1.0, 1.5, 0.5, 1.0],
                    "values_b64": encode_grid_values(grid + e),
                    "height": 0.42,
                    "goal": None,
                }
                for e in (0, 20)
            ],
        }
        assert api.post(f"/worker/runs/{rid}/results", json=body).status_code == 200
        ckpt = api.put(
            f"/worker/runs/{rid}/checkpoint",
            params={"episode": 40, "worker": f"w{n}"},
            content=bytes([n]) * 1000,
        )
        assert ckpt.status_code == 200, ckpt.text
        status = ("succeeded", "failed", "cancelled")[n]
        fin = {"worker": f"w{n}", "status": status, "error": "boom" if n == 1 else None}
        assert api.post(f"/worker/runs/{rid}/finish", json=fin).status_code == 200
    queued = api.get("/runs", params={"status": "queued"}).json()["runs"]
    assert api.post(f"/runs/{queued[0]['id']}/cancel").status_code == 200


def _rows(url: str) -> dict[str, list[tuple[Any, ...]]]:
    """Every row of every table, typed by the models (JSON decoded, aware datetimes)."""
    db = Database.open(url)
    try:
        with db.read_engine.connect() as conn:
            out = {
                t.name: [tuple(r) for r in conn.execute(select(t).order_by(*t.primary_key))]
                for t in TABLES
            }
            out["change_counter"] = [tuple(r) for r in conn.execute(select(ChangeCounter.value))]
        return out
    finally:
        db.dispose()


@pytest.mark.slow
def test_copy_sqlite_to_postgresql_keeps_every_row(
    tmp_path: Path, postgres_cluster: PostgresCluster
) -> None:
    server = LiveServer(tmp_path / "lab", db_path=tmp_path / "lab" / "experiments.db").start()
    try:
        with server.client() as api:
            _fill(api)
            before = {
                "runs": api.get("/runs", params={"limit": 100}).json(),
                "metrics": api.get("/runs/3/metrics").json(),
                "grids": api.get("/runs/3/grids", params={"full": 1}).json(),
                "sweeps": api.get("/sweeps").json(),
            }
    finally:
        server.stop()
    source = server.database_url
    target = postgres_cluster.create_database("copy")

    out = subprocess.run(
        [*ugarl_command(), "db", "copy", "--from", source, "--to", target],
        cwd=REPO, env=server.env, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr
    assert "120 episode_metrics" in out.stderr and "3 checkpoints" in out.stderr, out.stderr

    rows = _rows(source)
    assert len(rows["runs"]) == 5 and len(rows["grids"]) == 6 and len(rows["eval_metrics"]) == 12
    assert _rows(target) == rows  # every column of every row

    # A server on the copy answers as the old one did, and new ids follow the copied ones.
    copy = LiveServer(tmp_path / "lab", database_url=target).start()
    try:
        with copy.client() as api:
            assert api.get("/runs", params={"limit": 100}).json() == before["runs"]
            assert api.get("/runs/3/metrics").json() == before["metrics"]
            assert api.get("/runs/3/grids", params={"full": 1}).json() == before["grids"]
            assert api.get("/sweeps").json() == before["sweeps"]
            new = api.post("/runs", json={"config": TINY}).json()["runs"][0]
            assert new["id"] == 6
    finally:
        copy.stop()

    # The copied reference names the same file, with its recorded size and checksum.
    db = Database.open(target)
    try:
        with db.read() as s:
            run = s.get(Run, 1)
            assert run is not None and run.checkpoint_path is not None
            data = (copy.data_dir / run.checkpoint_path).read_bytes()
            assert data == bytes([0]) * 1000 and run.checkpoint_bytes == 1000
            assert run.checkpoint_sha256 == hashlib.sha256(data).hexdigest()
    finally:
        db.dispose()

    # Back from PostgreSQL into a new SQLite file: the same rows again.
    back = f"sqlite:///{tmp_path / 'back.db'}"
    copy_database(target, back)
    assert _rows(back)["episode_metrics"] == rows["episode_metrics"]


@pytest.mark.slow
def test_copy_refuses_a_used_target_and_an_old_source(
    tmp_path: Path, postgres_cluster: PostgresCluster
) -> None:
    source = f"sqlite:///{tmp_path / 'a.db'}"
    db = Database.open(source)
    db.migrate()
    db.dispose()
    target = postgres_cluster.create_database("used")
    assert copy_database(source, target)["runs"] == 0  # an empty database copies too
    server = LiveServer(tmp_path / "t", database_url=target).start()
    try:
        with server.client() as api:
            assert api.post("/runs", json={"config": TINY}).status_code == 201
    finally:
        server.stop()
    with pytest.raises(CopyError, match="already holds 1 rows in runs"):
        copy_database(source, target)

    old = tmp_path / "old.db"
    db = Database.open(f"sqlite:///{old}")
    with db.write_engine.connect() as conn:
        cfg = alembic_config()
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, "0002")
    db.dispose()
    with pytest.raises(CopyError, match="ugarl db migrate"):
        copy_database(f"sqlite:///{old}", postgres_cluster.create_database("new"))
