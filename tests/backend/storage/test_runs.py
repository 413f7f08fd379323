"""Creating, listing, cancelling, retrying and deleting runs (the user's side)."""

from __future__ import annotations

import pytest

from backend.db import Database
from backend.errors import Conflict, NotFound
from backend.settings import Settings
from backend.storage import checkpoints, leases, runs
from backend.storage.common import get_run

from .conftest import load, queue


def test_create_queues_with_copied_filter_columns(db: Database) -> None:
    (rid,) = queue(db, critic="nn", steps=700)
    run = load(db, rid)
    assert (run.status, run.attempts, run.env_steps, run.episodes) == ("queued", 0, 0, 0)
    assert (run.task, run.critic, run.seed, run.total_steps) == ("reach_2d", "nn", 0, 700)
    assert run.name == "reach_2d/nn/s0" and run.tags == ["t"]
    assert run.code_version == "test-version" and run.config["steps"] == 700


def test_list_filters_and_pages_newest_first(db: Database) -> None:
    mc = queue(db, 3)
    nn = queue(db, 2, critic="nn")
    with db.read() as s:
        found, total = runs.list_runs(s)
        assert [r.id for r in found] == sorted(mc + nn, reverse=True) and total == 5
        found, total = runs.list_runs(s, critic="nn")
        assert [r.id for r in found] == sorted(nn, reverse=True) and total == 2
        found, total = runs.list_runs(s, limit=2, offset=1)
        assert [r.id for r in found] == sorted(mc + nn, reverse=True)[1:3] and total == 5
        assert runs.list_runs(s, tag="t")[1] == 5 and runs.list_runs(s, tag="x")[1] == 0
        assert runs.list_runs(s, q="nn/s1")[1] == 1
        assert runs.list_runs(s, q="%")[1] == 0  # LIKE wildcards are escaped
        assert runs.list_runs(s, status=["running"])[1] == 0


def test_cancel_queued_is_immediate_running_is_requested(db: Database, settings: Settings) -> None:
    first, second = queue(db, 2)
    with db.write() as s:
        leases.claim(s, "w:1", settings)  # takes the oldest: `first`
    with db.write() as s:
        assert runs.cancel_run(s, second).status == "cancelled"
    with db.write() as s:
        run = runs.cancel_run(s, first)
        assert run.status == "running" and run.cancel_requested
    with db.write() as s, pytest.raises(Conflict, match="only queued or running"):
        runs.cancel_run(s, second)
    assert load(db, second).finished_at is not None


def test_retry_requeues_failed_with_fresh_attempts(db: Database, settings: Settings) -> None:
    (rid,) = queue(db)
    with db.write() as s, pytest.raises(Conflict, match="only failed or cancelled"):
        runs.retry_run(s, rid, settings.data_dir)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    with db.write() as s:
        leases.finish(s, rid, "w:1", lease, "failed", "boom", "Traceback ...")
    with db.write() as s:
        run = runs.retry_run(s, rid, settings.data_dir)
        assert (run.status, run.attempts, run.error, run.worker) == ("queued", 0, None, None)
        assert run.finished_at is None and run.traceback is None


def test_delete_removes_rows_and_files_but_not_while_running(
    db: Database, settings: Settings
) -> None:
    (rid,) = queue(db)
    with db.write() as s:
        leases.claim(s, "w:1", settings)
    folder = checkpoints.run_dir(settings.data_dir, rid)
    folder.mkdir(parents=True)
    (folder / "ckpt.bin").write_bytes(b"x")
    with db.write() as s, pytest.raises(Conflict, match="cancel it first"):
        runs.delete_run(s, rid, settings.data_dir)
    with db.write() as s:
        runs.cancel_run(s, rid)
    with db.write() as s:
        runs.delete_run(s, rid, settings.data_dir)
    assert not folder.exists()
    with db.read() as s, pytest.raises(NotFound):
        get_run(s, rid)
