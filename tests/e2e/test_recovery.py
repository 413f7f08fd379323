"""Hostile checkpoints and stops of every kind, end to end (real server, real workers).

- A token holder who claims a run and uploads a pickle payload as its checkpoint cannot
  run code in the worker that resumes it: the worker refuses the file and fails the run
  with an error that says so; a retry from scratch then trains it.
- A worker stopped by SIGTERM (checkpoint at a cycle boundary) or SIGKILL (last periodic
  checkpoint) and resumed by another gives exactly the rows of an uninterrupted run.
- ``ugarl serve`` stopped by SIGTERM, or killed (-9) while its local worker is still
  flushing, takes that worker's run back at once when it restarts, without charging an
  attempt, and the resumed run equals an uninterrupted one.
"""

from __future__ import annotations

import contextlib
import os
import signal
from pathlib import Path
from typing import Any

import httpx
import pytest
import torch

from tests.support.server import LiveServer

from .support import (
    TINY,
    TOKEN,
    checkpoint_episode,
    create_run,
    get_run,
    stored_rows,
    wait_status,
    wait_until,
)

pytestmark = pytest.mark.slow

FINISHED = {"succeeded", "failed", "cancelled"}
#: 12 episodes, a checkpoint every 2: long enough to stop in the middle.
CFG: dict[str, Any] = {**TINY, "steps": 600}
#: The rows of an uninterrupted run of CFG: the same on every server (training is
#: deterministic), so the first test that needs them trains it and the others reuse them.
_REFERENCE: list[dict[str, Any]] = []


@pytest.fixture
def server_env() -> dict[str, str]:
    """A short lease: a run left ``running`` by a stopped worker is requeued within seconds."""
    return {"UGARL_LEASE_SECONDS": "3"}


class Payload:
    """Unpickling this writes ``marker`` (what an attacker's checkpoint would do)."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self) -> tuple[Any, ...]:
        return (os.system, (f"touch {self.marker}",))


def reference_rows(api: httpx.Client) -> dict[str, Any]:
    if not _REFERENCE:
        run_id = create_run(api, CFG)
        assert wait_status(api, run_id, FINISHED, timeout=180)["status"] == "succeeded"
        _REFERENCE.append(stored_rows(api, run_id))
    return _REFERENCE[0]


def test_a_pickle_checkpoint_never_runs_code_in_a_real_worker(
    live_server: LiveServer, api: httpx.Client, spawn_worker, tmp_path: Path
) -> None:
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil.pt"
    torch.save({"format": "ugarl-checkpoint/2", "state": Payload(marker)}, evil)
    run_id = create_run(api, TINY)
    # The attacker holds the token: claims the run as a fake worker, uploads the payload,
    # then goes silent; the lease expires and a real worker claims the run.
    claimed = api.post("/worker/claim", json={"worker": "attacker:1"}).json()
    assert claimed["run"]["id"] == run_id
    up = api.put(
        f"/worker/runs/{run_id}/checkpoint",
        params={"episode": 4, "worker": "attacker:1"},
        content=evil.read_bytes(),
        headers={"X-Ugarl-Lease": claimed["lease"]},
    )
    assert up.status_code == 200, up.text
    worker = spawn_worker()
    final = wait_status(api, run_id, FINISHED, timeout=120)
    assert not marker.exists(), "the checkpoint ran code in the worker"
    assert final["status"] == "failed", (final, worker.log())
    assert "CheckpointRefused" in final["error"] and "refused" in final["error"]
    assert f"run{run_id}-checkpoint-episode4" in final["error"]  # names the checkpoint
    # The user retries from scratch: the rows and the bad file go, the run trains.
    assert api.post(f"/runs/{run_id}/retry", json={"from": "scratch"}).status_code == 200
    done = wait_status(api, run_id, FINISHED, timeout=120)
    assert done["status"] == "succeeded", (done, worker.log())
    assert not marker.exists()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGKILL], ids=["sigterm", "sigkill"])
def test_a_stopped_worker_resumes_exactly_like_an_uninterrupted_run(
    live_server: LiveServer, api: httpx.Client, spawn_worker, sig: int
) -> None:
    first = spawn_worker()
    reference = reference_rows(api)
    run_id = create_run(api, CFG)
    wait_until(lambda: (checkpoint_episode(api, run_id) or 0) >= 4, 120, 0.05, "a checkpoint")
    first.signal(sig)
    first.wait(60)
    left = get_run(api, run_id)["status"]  # left running; requeued once the lease expires
    assert left in ("running", "queued"), "finished before the stop; raise steps"
    second = spawn_worker()
    final = wait_status(api, run_id, FINISHED, timeout=180)
    assert final["status"] == "succeeded", (final, second.log())
    assert final["attempts"] == 2
    assert stored_rows(api, run_id) == reference


def _pid(worker: str) -> int:
    return int(worker.rsplit(":", 1)[1])


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


@pytest.mark.parametrize("stop", ["sigterm", "kill"])
def test_serve_restart_takes_back_its_local_workers_run_at_once(tmp_path: Path, stop: str) -> None:
    """With the default 60 s lease: waiting for its expiry would time this test out."""
    server = LiveServer(tmp_path / "serve", token=TOKEN, workers=1)
    server.start()
    holder = None
    try:
        with server.client() as api:
            reference = reference_rows(api)
            run_id = create_run(api, CFG)
            wait_until(
                lambda: (checkpoint_episode(api, run_id) or 0) >= 4, 120, 0.05, "a checkpoint"
            )
            old_worker = get_run(api, run_id)["worker"]
            holder = _pid(old_worker)
        if stop == "sigterm":
            assert server.stop(signal.SIGTERM, timeout=60) == 0
        else:
            server.kill()  # the local worker gets SIGTERM and keeps flushing meanwhile
            assert not _gone(holder)
        server.start()
        with server.client() as api:
            # Taken from the old holder at once (its 60 s lease is not waited for) and
            # resumed by the new server's worker.
            wait_until(lambda: get_run(api, run_id)["worker"] != old_worker, 20, 0.1, "the requeue")
            final = wait_status(api, run_id, FINISHED, timeout=180)
            assert final["status"] == "succeeded", (final, server.log())
            assert final["attempts"] == 1  # the server's own stop is not the run's fault
            assert stored_rows(api, run_id) == reference
        wait_until(lambda: _gone(holder), 40, 0.2, "the previous server's worker to exit")
    finally:
        server.stop()
        if holder is not None and not _gone(holder):
            with contextlib.suppress(ProcessLookupError):
                os.kill(holder, signal.SIGKILL)
