"""Claim, heartbeat, finish, lease expiry and restart recovery (the worker's side)."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
from datetime import timedelta
from typing import Any

import pytest
from sqlalchemy import select

from backend.db import Database
from backend.errors import Conflict, Forbidden
from backend.models import EpisodeMetric, EvalMetric, Grid, Run, utcnow
from backend.settings import Settings
from backend.storage import leases, results
from backend.storage.common import LeaseHolder
from tests.support.records import episode_row, eval_row, grid_row
from worker.contract.compat import vocabulary
from worker.contract.records import EpisodeRecord, EvaluationRecord, GridRecord

from .conftest import load, queue


def _expire(db: Database, run_id: int) -> None:
    with db.write() as s:
        run = s.get(Run, run_id)
        assert run is not None
        run.lease_expires_at = utcnow() - timedelta(seconds=1)
        s.commit()


def test_claim_takes_the_oldest_queued_run_once(db: Database, settings: Settings) -> None:
    first, second = queue(db, 2)
    with db.write() as s:
        claimed = leases.claim(s, "w:1", settings, code_version="worker-sha")
        assert claimed is not None
        run, lease = claimed
        assert run.id == first and len(lease) >= 32 and run.lease_hash != lease
        assert (run.status, run.worker, run.attempts, run.code_version) == (
            "running",
            "w:1",
            1,
            "worker-sha",
        )
        assert run.lease_expires_at > utcnow() + timedelta(seconds=59)
    with db.write() as s:
        assert leases.claim(s, "w:2", settings)[0].id == second  # type: ignore[index]
    with db.write() as s:
        assert leases.claim(s, "w:3", settings) is None


def test_heartbeat_extends_the_holders_lease_and_tells_others_they_lost(
    db: Database, settings: Settings
) -> None:
    (rid,) = queue(db)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    _expire(db, rid)  # not yet noticed: only claims and the periodic check expire leases
    with db.write() as s:
        out = leases.heartbeat(
            s, LeaseHolder(rid, lease, "w:1"), settings=settings, env_steps=150, episodes=3
        )
    assert out["lost"] is False and out["cancelled"] is False and out["lease_expires_at"]
    run = load(db, rid)
    assert (run.env_steps, run.episodes) == (150, 3) and run.lease_expires_at > utcnow()
    with db.write() as s:
        assert leases.heartbeat(s, LeaseHolder(rid, lease, "w:2"), settings=settings) == {
            "cancelled": False,
            "lost": True,
            "lease_expires_at": None,
        }


def test_finish_is_idempotent_and_only_for_the_holder(db: Database, settings: Settings) -> None:
    (rid,) = queue(db)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    with db.write() as s, pytest.raises(Conflict, match="not held by worker 'w:2'"):
        leases.finish(s, LeaseHolder(rid, lease, "w:2"), status="succeeded")
    with db.write() as s, pytest.raises(Conflict, match="not the run's current one"):
        leases.finish(s, LeaseHolder(rid, "another-lease", "w:1"), status="succeeded")
    with db.write() as s, pytest.raises(Forbidden):
        leases.finish(s, LeaseHolder(rid, None, "w:1"), status="succeeded")
    with db.write() as s:
        done = leases.finish(s, LeaseHolder(rid, lease, "w:1"), status="succeeded")
        finished_at, rev = done.finished_at, done.rev
    with db.write() as s:  # a retried request changes nothing
        again = leases.finish(s, LeaseHolder(rid, lease, "w:1"), status="succeeded")
        assert (again.finished_at, again.rev) == (finished_at, rev)
    with db.write() as s, pytest.raises(Conflict):
        leases.finish(s, LeaseHolder(rid, lease, "w:1"), status="failed", error="late")


def test_expired_lease_requeues_then_fails_after_max_attempts(
    db: Database, settings: Settings
) -> None:
    (rid,) = queue(db)
    for attempt in (1, 2):  # settings.max_attempts == 2
        with db.write() as s:
            assert leases.claim(s, f"w:{attempt}", settings)[0].attempts == attempt  # type: ignore[index]
        _expire(db, rid)
        with db.write() as s:
            assert [r.id for r in leases.expire_leases(s, settings)] == [rid]
            s.commit()
    run = load(db, rid)
    assert run.status == "failed" and run.worker is None
    assert "gave up after 2 attempts (max_attempts=2)" in (run.error or "")


def test_expired_lease_of_a_cancel_requested_run_cancels_it(
    db: Database, settings: Settings
) -> None:
    from backend.storage import runs

    (rid,) = queue(db)
    with db.write() as s:
        leases.claim(s, "w:1", settings)
    with db.write() as s:
        runs.cancel_run(s, rid)
    _expire(db, rid)
    with db.write() as s:
        leases.expire_leases(s, settings)
        s.commit()
    assert load(db, rid).status == "cancelled"


def test_reclaim_drops_rows_after_the_checkpoint(db: Database, settings: Settings) -> None:
    (rid,) = queue(db)
    with db.write() as s:
        _, lease = leases.claim(s, "w:1", settings)  # type: ignore[misc]
    with db.write() as s:
        results.upload_results(
            s,
            LeaseHolder(rid, lease, "w:1"),
            settings=settings,
            episodes=[EpisodeRecord.model_validate(episode_row(e)) for e in range(6)],
            evaluations=[
                EvaluationRecord.model_validate(eval_row(k, 2 * (k + 1), 100 * (k + 1), k / 4))
                for k in range(3)
            ],
            grids=[GridRecord.model_validate(grid_row(e, [[0.5]])) for e in range(6)],
        )
    with db.write() as s:
        run = s.get(Run, rid)
        assert run is not None
        run.checkpoint_episode = 4  # the checkpoint covers episodes 0..3
        s.commit()
    _expire(db, rid)
    with db.write() as s:
        run, _ = leases.claim(s, "w:2", settings)  # type: ignore[misc]
        assert (run.episodes, run.env_steps) == (4, 200)
        assert run.latest_test_success == 0.25  # epoch 1 (episode 4) is the latest kept
    assert _keys(db, EpisodeMetric.episode, rid) == [0, 1, 2, 3]
    assert _keys(db, EvalMetric.epoch, rid) == [0, 1]
    assert _keys(db, Grid.episode, rid) == [0, 1, 2, 3]


def _keys(db: Database, column: Any, run_id: int) -> list[int]:
    with db.read() as s:
        return sorted(s.scalars(select(column).where(column.table.c.run_id == run_id)))


def _dead_pid() -> int:
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return proc.pid


def test_worker_process_gone_knows_only_this_machines_processes() -> None:
    host = socket.gethostname()
    assert leases.worker_process_gone(f"{host}:{_dead_pid()}")
    assert not leases.worker_process_gone(f"{host}:{os.getpid()}")
    assert not leases.worker_process_gone(f"elsewhere:{_dead_pid()}")
    assert not leases.worker_process_gone("a-name-without-pid")
    assert leases.worker_process_gone(None)


def test_restart_requeues_runs_of_gone_local_workers_only(db: Database, settings: Settings) -> None:
    gone, alive, remote = queue(db, 3)
    host = socket.gethostname()
    for worker in (f"{host}:{_dead_pid()}", f"{host}:{os.getpid()}", "other-host:12"):
        with db.write() as s:
            leases.claim(s, worker, settings)
    with db.write() as s:
        assert leases.recover_interrupted(s, settings) == 1
    run = load(db, gone)
    assert (run.status, run.attempts, run.worker) == ("queued", 0, None)  # not counted
    for rid in (alive, remote):
        run = load(db, rid)
        assert run.status == "running" and run.attempts == 1
        assert run.lease_expires_at > utcnow() + timedelta(seconds=59)


def test_restart_takes_back_the_runs_of_the_previous_servers_local_workers(
    db: Database, settings: Settings
) -> None:
    """Its local worker may still be alive and flushing; its lease was the old server's."""
    local, remote = queue(db, 2)
    with db.write() as s:
        _, old = leases.claim(s, f"{socket.gethostname()}:{os.getpid()}", settings, local="srv1")  # type: ignore[misc]
    with db.write() as s:
        leases.claim(s, "other-host:12", settings)
    with db.write() as s:
        assert leases.recover_interrupted(s, settings) == 1
    run = load(db, local)
    assert (run.status, run.attempts, run.worker, run.lease_hash) == ("queued", 0, None, None)
    assert load(db, remote).status == "running"
    with db.write() as s, pytest.raises(Conflict):  # the old holder is refused from now on
        leases.heartbeat(
            s, LeaseHolder(local, old, f"{socket.gethostname()}:{os.getpid()}"), settings=settings
        )


def test_a_vocabulary_claim_scans_in_growing_pages_up_to_its_cap(
    db: Database, settings: Settings, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Past the runs a worker cannot read to the first it can (over pages of 1, 10, ...); none
    when that one lies beyond ``MAX_READABLE_SCAN`` queued runs."""
    older = vocabulary()
    del older["learner_masks"]
    blocked = queue(db, 12, learner_masks="row")
    (plain,) = queue(db, 1)
    with db.write() as s:
        got = leases.claim(s, "old:1", settings, vocabulary=older)
        assert got is not None and got[0].id == plain
    (later,) = queue(db, 1)
    monkeypatch.setattr(leases, "MAX_READABLE_SCAN", 11)  # pages of 1 and 10: 11 read
    with db.write() as s:
        assert leases.claim(s, "old:2", settings, vocabulary=older) is None
    assert all(load(db, r).status == "queued" for r in [*blocked, later])
    monkeypatch.setattr(leases, "MAX_READABLE_SCAN", 111)
    with db.write() as s:
        got = leases.claim(s, "old:3", settings, vocabulary=older)
        assert got is not None and got[0].id == later
    with db.write() as s:
        got = leases.claim(s, "new:1", settings, vocabulary=vocabulary())
        assert got is not None and got[0].id == blocked[0]
