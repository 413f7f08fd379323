"""HttpReporter against a real server: buffering, capped backoff, ordering, lease signals.

The reporter runs in the test process; the server is a real subprocess. To
make the API unreachable without restarting the server, the reporter talks through a
:class:`TcpGate` that refuses connections while closed, or the server is
frozen with SIGSTOP so requests hang until the client's timeout.
"""

from __future__ import annotations

import os
import signal
import statistics
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from tests.e2e.support import checkpoint_episode, create_run, get_run, metrics, stored_checkpoint
from tests.support.records import TRAINABLE as TINY
from tests.support.records import episode_row as plain_episode_row
from tests.support.server import TOKEN, LiveServer, TcpGate, wait_until
from worker.client.http import Aborted, Backoff, Connection
from worker.client.reporter import HttpReporter, ReporterOptions

pytestmark = pytest.mark.slow

WORKER = "unit-test:1"
FAST = ReporterOptions(batch_seconds=0.1, backoff=Backoff(0.05, 0.4), heartbeat_seconds=0.3)


#: run id -> the lease token its claim gave out (the reporter sends it with every call)
LEASES: dict[int, str] = {}


@pytest.fixture
def claimed(api: httpx.Client) -> int:
    """A run claimed by ``WORKER``: the reporter may stream to it."""
    run_id = create_run(api, TINY)
    resp = api.post("/worker/claim", json={"worker": WORKER})
    assert resp.status_code == 200 and resp.json()["run"]["id"] == run_id, resp.text
    LEASES[run_id] = resp.json()["lease"]
    return run_id


def episode_row(i: int) -> dict[str, Any]:
    """An episode record with the numpy types and non-finite floats train() may hand over."""
    return {
        "episode": i,
        "env_steps": np.int64(50 * (i + 1)),
        "success": np.float32(i % 2),
        "return": -50.0 + i * 0.1,
        "collisions": 0,
        "initial_pos": np.array([1.3, 0.75, 0.42]),
        "goal": (1.2, 0.8, 0.42),
        "score_mean": np.float64(0.1),
        "score_std": None,
        "critic_loss": float("nan") if i == 3 else 0.5,
        "actor_loss": float("inf") if i == 4 else -0.1,
        "q_mean": -1.0,
        "sigma_mean": 0.01,
        "dropout_rates": None,
        "wall_time": 0.1 * i,
    }


def eval_row(epoch: int, episode: int) -> dict[str, Any]:
    return {"epoch": epoch, "episode": episode, "env_steps": 50 * episode, "test_success": 0.5,
            "safe_success": None, "test_return": -20.0}  # fmt: skip


def grid_record(episode: int, values: np.ndarray) -> dict[str, Any]:
    return {"episode": episode, "shape": list(values.shape), "extent": [1.0, 1.6, 0.4, 1.1],
            "height": 0.42, "values": values, "initial_pos": [1.3, 0.75], "goal": [1.2, 0.8],
            "obstacle": None}  # fmt: skip


def write_checkpoint(path: Path, data: bytes) -> None:
    """Like worker.core.checkpoint.save_checkpoint: temp file + atomic rename."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


def test_buffers_while_unreachable_then_delivers_everything(
    live_server: LiveServer, api: httpx.Client, claimed: int, tmp_path: Path
):
    gate = TcpGate(live_server.port)  # closed: connection refused, the server keeps its state
    rep = HttpReporter(
        Connection(gate.url, TOKEN, LEASES[claimed]),
        claimed,
        WORKER,
        spool_dir=tmp_path / "spool",
        options=FAST,
    )
    rep.start()
    rng = np.random.default_rng(0)
    grids: dict[int, np.ndarray] = {}
    ckpt = tmp_path / "checkpoint.pt"
    contents = {100: os.urandom(50_000), 200: os.urandom(60_000)}
    calls = []
    try:
        for i in range(200):
            t0 = time.perf_counter()
            rep.episode(episode_row(i))
            if (i + 1) % 10 == 0:
                rep.evaluation(eval_row((i + 1) // 10 - 1, i + 1))
            if i % 20 == 0:
                grids[i] = rng.random((8, 8), dtype=np.float32)
                rep.grid(grid_record(i, grids[i]))
            if i + 1 in contents:
                write_checkpoint(ckpt, contents[i + 1])
                rep.checkpoint(ckpt, i + 1)
            calls.append(time.perf_counter() - t0)
        # Training never waits for the network: each hand-over is microseconds.
        assert statistics.median(calls) < 0.002, statistics.median(calls)
        assert max(calls) < 0.1, max(calls)

        time.sleep(1.0)  # several failed attempts with backoff
        assert rep.pending() == 200 + 20 + 10 + 2
        assert rep.stats.failed_requests >= 3
        assert not rep.stopping
        assert metrics(api, claimed)["episodes"] == []
        # The first checkpoint is superseded by the second and no longer on disk.
        assert sorted(p.name for p in (tmp_path / "spool").iterdir()) == [
            "checkpoint-000000200.bin"
        ]

        gate.open()
        opened = time.monotonic()
        assert rep.flush(timeout=30)
        # Capped backoff: delivery resumes within one maximal delay of the API's return.
        assert time.monotonic() - opened < FAST.backoff.maximum + 2.5
        assert rep.finish("succeeded")
    finally:
        rep.close()
        gate.close()

    m = metrics(api, claimed)
    rows = sorted(m["episodes"], key=lambda r: r["episode"])
    assert [r["episode"] for r in rows] == list(range(200))
    assert [r["env_steps"] for r in rows] == [50 * (i + 1) for i in range(200)]
    assert rows[3]["critic_loss"] is None  # NaN travels as null
    assert rows[5]["critic_loss"] == 0.5
    assert [r["epoch"] for r in sorted(m["evaluations"], key=lambda r: r["epoch"])] == list(
        range(20)
    )
    listed = api.get(f"/runs/{claimed}/grids").json()["grids"]
    assert sorted(g["episode"] for g in listed) == sorted(grids)
    served = np.array(api.get(f"/runs/{claimed}/grids/40").json()["values"], dtype=np.float32)
    np.testing.assert_array_equal(served, grids[40])  # float32 bit-exact via values_b64
    assert checkpoint_episode(api, claimed) == 200
    assert stored_checkpoint(live_server, claimed) == contents[200]
    assert rep.stats.checkpoints == 1  # the superseded one was never uploaded
    assert all(acked >= episode for episode, acked in rep.stats.checkpoint_acks)
    run = get_run(api, claimed)
    assert run["status"] == "succeeded" and run["episodes"] == 200
    assert rep.stats.outage_seconds > 0.5


def test_checkpoints_follow_their_rows(live_server: LiveServer, api, claimed: int, tmp_path: Path):
    """With the API up, every checkpoint upload comes after the rows it covers."""
    rep = HttpReporter(
        Connection(live_server.url, TOKEN, LEASES[claimed]),
        claimed,
        WORKER,
        spool_dir=tmp_path / "spool",
        options=FAST,
    )
    ckpt = tmp_path / "checkpoint.pt"
    with rep:
        for i in range(60):
            rep.episode(episode_row(i))
            if (i + 1) % 4 == 0:
                write_checkpoint(ckpt, f"state after {i + 1}".encode())
                rep.checkpoint(ckpt, i + 1)
                time.sleep(0.03)
        assert rep.flush(timeout=30)
        assert rep.stats.checkpoint_acks, "no checkpoint uploaded"
        assert all(acked >= episode for episode, acked in rep.stats.checkpoint_acks)
        assert rep.stats.checkpoint_acks[-1][0] == 60
    assert stored_checkpoint(live_server, claimed) == b"state after 60"


def test_hung_api_does_not_block_training(
    live_server: LiveServer, api, claimed: int, tmp_path: Path
):
    """A frozen server (SIGSTOP): requests time out and are retried; nothing is lost."""
    rep = HttpReporter(
        Connection(live_server.url, TOKEN, LEASES[claimed], timeout=1.0),
        claimed,
        WORKER,
        spool_dir=tmp_path / "spool",
        options=FAST,
    )
    assert live_server.proc is not None
    pid = live_server.proc.pid
    with rep:
        os.kill(pid, signal.SIGSTOP)
        try:
            t0 = time.monotonic()
            for i in range(100):
                rep.episode(episode_row(i))
                time.sleep(0.02)  # "training"
            assert time.monotonic() - t0 < 2 * 100 * 0.02 + 1.0
            time.sleep(1.5)
            assert rep.pending() > 0
        finally:
            os.kill(pid, signal.SIGCONT)
        assert rep.flush(timeout=30)
        assert rep.finish("succeeded")
    assert sorted(r["episode"] for r in metrics(api, claimed)["episodes"]) == list(range(100))


def test_cancellation_reaches_should_stop(
    live_server: LiveServer, api, claimed: int, tmp_path: Path
):
    rep = HttpReporter(
        Connection(live_server.url, TOKEN, LEASES[claimed]),
        claimed,
        WORKER,
        spool_dir=tmp_path / "spool",
        options=FAST,
    )
    with rep:
        for i in range(5):
            assert not rep.should_stop()
            rep.episode(episode_row(i))
        assert api.post(f"/runs/{claimed}/cancel").status_code == 200
        wait_until(lambda: rep.stopping, 5, 0.05, "should_stop() after the cancel")
        assert rep.cancelled and not rep.lost
        assert rep.stop_ack_episodes == 5
        assert rep.finish("cancelled")
    run = get_run(api, claimed)
    assert run["status"] == "cancelled" and run["episodes"] == 5


def test_lost_lease_stops_without_uploading(
    live_server: LiveServer, api, claimed: int, tmp_path: Path
):
    """A reporter whose worker does not hold the lease stops at once and stores nothing."""
    rep = HttpReporter(
        Connection(live_server.url, TOKEN, "a-guessed-lease"),
        claimed,
        "intruder:2",
        spool_dir=tmp_path / "s",
        options=FAST,
    )
    with rep:
        rep.episode(episode_row(0))
        wait_until(lambda: rep.stopping, 5, 0.05, "should_stop() after the lost heartbeat")
        assert rep.lost and not rep.cancelled
        assert not rep.flush(timeout=1)
    assert metrics(api, claimed)["episodes"] == []
    assert get_run(api, claimed)["worker"] == WORKER  # the holder is untouched


def test_rejected_records_stop_the_run(live_server: LiveServer, api, claimed: int, tmp_path: Path):
    """A record the API refuses for good (422) stops training and is reported, not retried."""
    rep = HttpReporter(
        Connection(live_server.url, TOKEN, LEASES[claimed]),
        claimed,
        WORKER,
        spool_dir=tmp_path / "spool",
        options=FAST,
    )
    with rep:
        rep.episode({"episode": 0, "env_steps": -5})
        wait_until(lambda: rep.stopping, 5, 0.05, "should_stop() after the 422")
        assert rep.fatal and "422" in rep.fatal and "env_steps" in rep.fatal
        assert rep.finish("failed", rep.fatal)
    run = get_run(api, claimed)
    assert run["status"] == "failed" and "422" in run["error"]


class _SlowCheckpointAnswers(Connection):
    """The real connection, with the answer to a checkpoint GET held ``hold()`` on arrival:
    the heartbeats go on meanwhile, as they do while a large checkpoint streams in."""

    hold: Any = None

    def client(self, timeout: float | None = None) -> httpx.Client:
        client = super().client(timeout)

        def on_response(resp: httpx.Response) -> None:
            if resp.request.method == "GET" and resp.request.url.path.endswith("/checkpoint"):
                self.hold()

        client.event_hooks["response"] = [*client.event_hooks["response"], on_response]
        return client


def test_a_heartbeat_crossing_the_download_that_fails_the_run_is_not_a_lost_lease(
    live_server: LiveServer, api, claimed: int, caplog: pytest.LogCaptureFixture
):
    """The server fails the run while answering the checkpoint GET (410: the file is gone);
    heartbeats that arrive before the worker reads that answer say "lost". The reporter ends
    quietly: the run was ended by the server, the lease never went elsewhere."""
    rows = {"worker": WORKER, "episodes": [plain_episode_row(e) for e in range(3)]}
    assert api.post(f"/worker/runs/{claimed}/results", json=rows).status_code == 200
    put = api.put(
        f"/worker/runs/{claimed}/checkpoint",
        params={"episode": 3, "worker": WORKER},
        content=b"checkpoint bytes",
    )
    assert put.status_code == 200, put.text
    for path in live_server.data_dir.rglob("ckpt-*"):
        path.unlink()
    conn = _SlowCheckpointAnswers(live_server.url, TOKEN, LEASES[claimed])
    rep = HttpReporter(conn, claimed, WORKER, options=FAST)
    beats_after_failure: list[int] = []

    def hold() -> None:  # until two heartbeats were answered after the run failed
        assert get_run(api, claimed)["status"] == "failed"
        seen = rep.stats.heartbeats
        wait_until(lambda: rep.stats.heartbeats >= seen + 2, 10, 0.02, "two heartbeats")
        beats_after_failure.append(rep.stats.heartbeats - seen)

    conn.hold = hold
    with rep, caplog.at_level("WARNING", logger="worker.client"):
        resp = rep.download(
            "/worker/runs/{run_id}/checkpoint", "checkpoint download",
            accept=frozenset({404}), ends_run=frozenset({410}),
        )  # fmt: skip
        assert resp.status_code == 410, resp.text
        assert beats_after_failure and beats_after_failure[0] >= 2  # the race was run
        assert rep.stopping and not rep.lost
    assert "lease lost" not in caplog.text, caplog.text


def test_a_lease_lost_during_a_download_is_applied_when_it_returns(
    live_server: LiveServer, api, claimed: int, tmp_path: Path
):
    """The held-back "lost" is not dropped: a download by a worker that does not hold the
    lease stops it as lost, whatever the download's own answer."""
    rep = HttpReporter(
        Connection(live_server.url, TOKEN, "a-guessed-lease"), claimed, "intruder:2",
        spool_dir=tmp_path / "s", options=FAST,
    )  # fmt: skip
    with rep:
        with pytest.raises(Aborted):
            rep.download(
                "/worker/runs/{run_id}/checkpoint", "checkpoint download",
                accept=frozenset({404}), ends_run=frozenset({410}),
            )  # fmt: skip
        assert rep.lost and rep.stopping
    assert get_run(api, claimed)["worker"] == WORKER
