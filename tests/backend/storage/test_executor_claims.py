"""What an executor's tasks use: claiming one run id with its placement, ending a cancelled task."""

from __future__ import annotations

from backend.db import Database
from backend.settings import Settings
from backend.storage import leases, runs

from .conftest import load, queue

WHERE = {"node_id": "n" * 56, "node_ip": "127.0.0.1", "task_id": "t" * 48}


def test_claim_of_a_run_id_takes_that_run_only_while_it_is_queued(
    db: Database, settings: Settings
) -> None:
    first, second = queue(db, 2)
    with db.write() as s:
        claimed = leases.claim(s, "ray:1", settings, run_id=second, placement=WHERE)
        assert claimed is not None and claimed[0].id == second
    got = load(db, second)
    assert (got.status, got.worker, got.attempts) == ("running", "ray:1", 1)
    assert (got.node_id, got.node_ip, got.task_id) == (WHERE["node_id"], "127.0.0.1", "t" * 48)
    assert load(db, first).status == "queued"  # the oldest was not taken
    with db.write() as s:  # held already: nobody else gets it
        assert leases.claim(s, "ray:2", settings, run_id=second) is None
    with db.write() as s:  # a plain claim without placement clears the previous one
        claimed = leases.claim(s, "w:1", settings)
        assert claimed is not None and claimed[0].id == first and claimed[0].node_id is None


def test_a_stopped_task_ends_its_cancelled_run_and_nothing_else(
    db: Database, settings: Settings
) -> None:
    rid, other = queue(db, 2)
    for run_id in (rid, other):
        with db.write() as s:
            leases.claim(s, "ray:1", settings, run_id=run_id, placement=WHERE)
    with db.write() as s:  # not cancelled: the lease decides, not the executor
        assert leases.end_stopped_task(s, other, WHERE["task_id"]) is None
    with db.write() as s:
        runs.cancel_run(s, rid)
    with db.write() as s:  # another task's id: not this one's run
        assert leases.end_stopped_task(s, rid, "another-task") is None
    assert load(db, rid).status == "running"
    with db.write() as s:
        assert leases.end_stopped_task(s, rid, WHERE["task_id"]) is not None
    got = load(db, rid)
    assert got.status == "cancelled" and got.finished_at is not None
    assert load(db, other).status == "running"


def test_fail_unclaimed_fails_only_a_queued_run(db: Database, settings: Settings) -> None:
    rid, held = queue(db, 2)
    with db.write() as s:
        leases.claim(s, "w:1", settings, run_id=held)
    with db.write() as s:
        assert leases.fail_unclaimed(s, held, "boom") is None
    with db.write() as s:
        assert leases.fail_unclaimed(s, rid, "Ray task failed 3 times: boom") is not None
    got = load(db, rid)
    assert (got.status, got.error) == ("failed", "Ray task failed 3 times: boom")
    assert load(db, held).status == "running"
