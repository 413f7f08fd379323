"""Creating, listing, cancelling, retrying, continuing and deleting runs (the user's side)."""

from __future__ import annotations

import hashlib

import pytest

from backend.db import Database
from backend.errors import Conflict, Invalid, NotFound
from backend.settings import Settings
from backend.storage import checkpoints, leases, runs
from backend.storage.common import LeaseHolder, get_run

from .conftest import config, load, queue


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
        leases.finish(
            s,
            LeaseHolder(rid, lease, "w:1"),
            status="failed",
            error="boom",
            traceback="Traceback ...",
        )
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


def _succeeded_with_checkpoint(db: Database, settings: Settings, data: bytes) -> int:
    (rid,) = queue(db, steps=300)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    tmp = settings.data_dir / "upload.tmp"
    tmp.parent.mkdir(parents=True, exist_ok=True)
    tmp.write_bytes(data)
    digest = hashlib.sha256(data).hexdigest()
    with db.write() as s:
        checkpoints.store_checkpoint(
            s,
            LeaseHolder(rid, lease, "w:1"),
            data_dir=settings.data_dir,
            episode=6,
            upload=tmp,
            size=len(data),
            sha256=digest,
        )
    with db.write() as s:
        leases.finish(s, LeaseHolder(rid, lease, "w:1"), status="succeeded")
    return rid


def test_continue_copies_the_final_checkpoint_into_a_new_queued_run(
    db: Database, settings: Settings
) -> None:
    src = _succeeded_with_checkpoint(db, settings, b"state")
    longer = {**load(db, src).config, "steps": 600}
    with db.write() as s, pytest.raises(Invalid, match="not more than"):
        runs.continue_run(
            s,
            src,
            config={**longer, "steps": 300},
            name="n",
            tags=[],
            data_dir=settings.data_dir,
            code_version="v",
        )
    with db.write() as s:
        new = runs.continue_run(
            s,
            src,
            config=longer,
            name="n",
            tags=["x"],
            data_dir=settings.data_dir,
            code_version="v",
        ).id
    run, old = load(db, new), load(db, src)
    assert (run.status, run.continued_from, run.total_steps, run.tags) == (
        "queued",
        src,
        600,
        ["x"],
    )
    assert (run.checkpoint_episode, run.checkpoint_sha256) == (6, old.checkpoint_sha256)
    assert run.checkpoint_path != old.checkpoint_path and run.checkpoint_path.startswith(
        f"run-{new}/"
    )
    assert old.status == "succeeded" and old.config["steps"] == 300  # the source is left alone
    with db.write() as s:
        runs.delete_run(s, src, settings.data_dir)
    with db.read() as s:  # the new run's copy outlives the source
        assert checkpoints.checkpoint_problem(get_run(s, new), settings.data_dir) is None


def test_continue_refuses_an_altered_checkpoint_and_leaves_nothing(
    db: Database, settings: Settings
) -> None:
    src = _succeeded_with_checkpoint(db, settings, b"state")
    (settings.data_dir / load(db, src).checkpoint_path).write_bytes(b"st8te")
    longer = {**load(db, src).config, "steps": 600}
    with db.write() as s, pytest.raises(Conflict, match="does not match the checksum"):
        runs.continue_run(
            s, src, config=longer, name="n", tags=[], data_dir=settings.data_dir, code_version="v"
        )
    with db.read() as s:
        assert runs.list_runs(s)[1] == 1
    assert sorted(p.name for p in settings.data_dir.iterdir()) == [f"run-{src}"]


def test_a_batch_refused_midway_queues_nothing(db: Database, settings: Settings) -> None:
    """A study launch is one transaction: new runs, a continuation that works, then one that
    is refused (its source's checkpoint was altered) -> 409, and not one run or file stays."""
    good = _succeeded_with_checkpoint(db, settings, b"state")
    bad = _succeeded_with_checkpoint(db, settings, b"other")
    (settings.data_dir / load(db, bad).checkpoint_path).write_bytes(b"0ther")
    with db.read() as s:
        before = runs.list_runs(s)[1]
    folders = sorted(p.name for p in settings.data_dir.iterdir())
    longer = {**load(db, good).config, "steps": 600}
    fresh = config(seed=7)
    batches = [
        runs.QueueBatch(tags=["study:x"], new=[(fresh, "fresh")], continues=[(good, longer)]),
        runs.QueueBatch(tags=["study:x"], continues=[(bad, longer)]),
    ]
    with db.write() as s, pytest.raises(Conflict, match="does not match the checksum"):
        runs.queue_batches(s, batches, data_dir=settings.data_dir, code_version="v")
    with db.read() as s:
        assert runs.list_runs(s)[1] == before
        assert runs.list_runs(s, tag="study:x")[1] == 0
    assert sorted(p.name for p in settings.data_dir.iterdir()) == folders
    # Without the refused one the same launch queues all three, in order, at once.
    (settings.data_dir / load(db, bad).checkpoint_path).write_bytes(b"other")
    with db.write() as s:
        made = runs.queue_batches(s, batches, data_dir=settings.data_dir, code_version="v")
        names = [r.name for r in made]
        made_ids = [r.id for r in made]
    assert names[0] == "fresh" and [load(db, i).continued_from for i in made_ids] == [
        None,
        good,
        bad,
    ]
    assert all(load(db, i).status == "queued" for i in made_ids)
