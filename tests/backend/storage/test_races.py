"""Writers at once on one database: claims never share a run, and mixed writers never deadlock.

Each thread has its own sessions, as the API's thread pool does. On SQLite the
writers queue on BEGIN IMMEDIATE; on PostgreSQL they run concurrently (row locks,
``SKIP LOCKED`` claims), which is where a lock-order mistake would show up as a
deadlock error.
"""

from __future__ import annotations

import contextlib
import random
import threading
import time
from collections import Counter
from datetime import timedelta

import pytest

from backend.db import Database
from backend.errors import Conflict
from backend.models import Run, utcnow
from backend.settings import Settings
from backend.storage import leases, results, runs, sweeps
from backend.storage.common import LeaseHolder
from tests.backend.storage.conftest import config, queue
from tests.support.records import episode_row
from worker.contract.naming import run_name
from worker.contract.records import EpisodeRecord

CLAIMERS = 8


@pytest.mark.slow
def test_concurrent_claimers_never_get_the_same_run(db: Database, settings: Settings) -> None:
    ids = queue(db, 60)
    claimed: list[tuple[str, int]] = []
    errors: list[BaseException] = []
    lock = threading.Lock()
    barrier = threading.Barrier(CLAIMERS)

    def claimer(i: int) -> None:
        try:
            barrier.wait()
            while True:
                with db.write() as s:
                    got = leases.claim(s, f"host:{i}", settings)
                if got is None:
                    return
                run, _lease = got
                with lock:
                    claimed.append((f"host:{i}", run.id))
        except BaseException as exc:
            errors.append(exc)

    threads = [threading.Thread(target=claimer, args=(i,)) for i in range(CLAIMERS)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(120)
    assert not errors, errors
    counts = Counter(rid for _, rid in claimed)
    assert sorted(counts) == ids and set(counts.values()) == {1}
    with db.read() as s:
        for worker, rid in claimed:
            run = s.get(Run, rid)
            assert run is not None and (run.status, run.worker, run.attempts) == (
                "running",
                worker,
                1,
            )


OPERATIONS = ("claim", "beat", "upload", "cancel", "sweep", "expire")
ROUNDS = 15


@pytest.mark.slow
def test_mixed_writers_do_not_deadlock(db: Database, settings: Settings) -> None:
    """Claims, heartbeats, uploads, cancels, sweep cancels and lease expiry, all at once."""
    queue(db, 10)
    stop = threading.Event()
    errors: list[BaseException] = []
    done: Counter[str] = Counter()

    def new_sweep() -> int:
        items = [(cfg := config(seed=s), run_name(cfg)) for s in range(3)]
        with db.write() as s:
            sweep, _ = sweeps.create_sweep(
                s, name="race", tags=[], base={}, grid={}, items=items, code_version=None
            )
            return sweep.id

    def actor(i: int) -> None:
        rng = random.Random(i)
        worker = f"host:{i}"
        held: dict[int, str] = {}  # run -> its lease token
        try:
            while not stop.is_set():
                op = rng.choice(OPERATIONS)
                sweep_id = new_sweep() if op == "sweep" else 0
                with db.write() as s, contextlib.suppress(Conflict):  # a lost race is a 409
                    if op == "claim" and (got := leases.claim(s, worker, settings)) is not None:
                        held[got[0].id] = got[1]
                    elif op == "beat" and held:
                        rid = rng.choice(list(held))
                        leases.heartbeat(
                            s,
                            LeaseHolder(rid, held[rid], worker),
                            settings=settings,
                            env_steps=50,
                            episodes=1,
                        )
                    elif op == "upload" and held:
                        rid = rng.choice(list(held))
                        eps = [EpisodeRecord.model_validate(episode_row(e)) for e in range(5)]
                        results.upload_results(
                            s, LeaseHolder(rid, held[rid], worker), settings=settings, episodes=eps
                        )
                    elif op == "cancel":
                        queued = runs.list_runs(s, status=("queued", "running"), limit=5)[0]
                        if queued:
                            runs.cancel_run(s, rng.choice(queued).id)
                    elif op == "sweep":
                        sweeps.cancel_sweep(s, sweep_id)
                    elif op == "expire":
                        # One row per transaction: this shortcut must not deadlock by itself.
                        for run in s.query(Run).filter(Run.status == "running").limit(1):
                            run.lease_expires_at = utcnow() - timedelta(seconds=1)
                        s.commit()
                        leases.expire_leases(s, settings)
                        s.commit()
                done[op] += 1
        except BaseException as exc:
            errors.append(exc)
            stop.set()

    threads = [threading.Thread(target=actor, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    # Until every kind of write has raced the others ROUNDS times (or one failed), not a fixed time.
    deadline = time.monotonic() + 120
    while not stop.wait(0.05) and time.monotonic() < deadline:
        if len(done) == len(OPERATIONS) and min(done.values()) >= ROUNDS:
            break
    stop.set()
    for t in threads:
        t.join(60)
    assert not errors, repr(errors[0])
    assert set(done) == set(OPERATIONS) and min(done.values()) >= ROUNDS, done
