"""The worker protocol end to end: real server, real SQLite file, real worker processes.

Each test trains a few tiny ``reach_2d`` runs (6-12 episodes of 50 steps) so it
stays well under a minute on a busy 2-core machine.
"""

from __future__ import annotations

import json
import math
import os
import re
import signal
import subprocess
import time

import pytest

from tests.support.server import ugarl_command

from .support import (
    HORIZON,
    REPO,
    TINY,
    TOKEN,
    LiveServer,
    TcpGate,
    WorkerProc,
    assert_complete,
    cancel_log_episodes,
    checkpoint_episode,
    create_run,
    get_run,
    metrics,
    wait_status,
    wait_until,
)

pytestmark = pytest.mark.slow


def test_sweep_of_two_runs_finishes_with_all_rows(live_server: LiveServer, api, spawn_worker):
    """`ugarl sweep --wait`, one worker: both runs succeed with rows 0..E-1, evaluations, grids."""
    spawn_worker()
    t0 = time.monotonic()
    out = subprocess.run(
        [*ugarl_command(), "sweep", "--api", live_server.url, "--token", TOKEN,
         "--base", json.dumps(TINY), "--grid", "seed=0:2", "--name", "e2e", "--wait",
         "--interval", "0.5"],
        cwd=REPO, capture_output=True, text=True, timeout=120,
    )  # fmt: skip
    assert out.returncode == 0, out.stdout + out.stderr
    sweep_id = int(re.search(r"sweep (\d+): 2 runs queued", out.stdout).group(1))
    summary = [line for line in out.stdout.splitlines() if " succeeded " in f" {line} "]
    assert len(summary) == 2, out.stdout
    assert time.monotonic() - t0 < 90

    runs = api.get(f"/sweeps/{sweep_id}").json()["runs"]
    assert [r["config"]["seed"] for r in runs] == [0, 1]
    for run in runs:
        assert run["status"] == "succeeded"
        assert run["attempts"] == 1
        assert run["episodes"] == TINY["steps"] // HORIZON
        assert run["env_steps"] == TINY["steps"]
        assert run["latest_test_success"] is not None
        m = assert_complete(api, run["id"], TINY)
        assert all(
            r["critic_loss"] is None or math.isfinite(r["critic_loss"]) for r in m["episodes"]
        )
        grid = api.get(f"/runs/{run['id']}/grids/3").json()
        values = grid["values"]  # uploaded as base64 float32, served as nested lists
        assert len(values) == TINY["grid_size"] and len(values[0]) == TINY["grid_size"]
        assert all(v is None or v >= 0 for row in values for v in row)
        assert checkpoint_episode(api, run["id"]) == TINY["steps"] // HORIZON


@pytest.mark.parametrize("server_env", [{"UGARL_LEASE_SECONDS": "3"}])
def test_killed_worker_run_is_resumed_by_another(live_server, api, spawn_worker):
    """SIGKILL mid-run: the lease expires, the other worker resumes from the checkpoint."""
    cfg = {**TINY, "steps": 500}
    episodes = cfg["steps"] // HORIZON
    # Both workers start now (their imports overlap); one claims, the other idles.
    workers = {w.pid: w for w in (spawn_worker(), spawn_worker())}
    run_id = create_run(api, cfg)
    # Kill as soon as a checkpoint is acknowledged: the reporter uploads rows
    # before the checkpoint that follows them, so episodes 0..E-1 are stored.
    ckpt = wait_until(lambda: checkpoint_episode(api, run_id), 60, 0.05, "a first checkpoint")
    holder = get_run(api, run_id)["worker"]
    victim = workers.pop(int(holder.rsplit(":", 1)[1]))
    victim.signal(signal.SIGKILL)
    victim.wait(10)
    (survivor,) = workers.values()
    before = get_run(api, run_id)
    assert before["status"] == "running", f"finished before the kill; raise steps: {before}"
    stored = [r["episode"] for r in metrics(api, run_id)["episodes"]]
    assert set(range(ckpt)) <= set(stored)
    assert before["episodes"] < episodes

    final = wait_status(api, run_id, {"succeeded", "failed", "cancelled"}, timeout=90)
    assert final["status"] == "succeeded", (final, survivor.log())
    assert final["attempts"] == 2
    m = re.search(rf"run {run_id}: resuming from checkpoint at episode (\d+)", survivor.log())
    assert m, survivor.log()
    assert int(m.group(1)) >= ckpt
    assert_complete(api, run_id, cfg)
    # The killed worker's collector child (forked by train()) may outlive it; a
    # plain SIGTERM must still end it (the runner's handlers are reset at fork).
    for pid in victim.group_alive():
        os.kill(pid, signal.SIGTERM)
    wait_until(lambda: not victim.group_alive(), 10, 0.1, "orphans to exit on SIGTERM")


def test_cancel_stops_within_one_episode(live_server, api, spawn_worker):
    """A cancelled run stops within one episode of the worker learning it and ends cancelled.

    One episode per cycle: the pipelined loop reports a cycle's episodes after
    collecting them, so with one episode per cycle the episode still in flight
    when the cancellation arrives is the only one that can follow it.
    """
    cfg = {**TINY, "steps": 5000, "episodes_per_cycle": 1}  # far more than the test lets it train
    run_id = create_run(api, cfg)
    worker = spawn_worker(heartbeat=0.3)
    wait_until(lambda: get_run(api, run_id)["episodes"] >= 2, 60, 0.1, "two episodes")
    assert api.post(f"/runs/{run_id}/cancel").status_code == 200
    final = wait_status(api, run_id, {"cancelled", "succeeded", "failed"}, timeout=30)
    assert final["status"] == "cancelled", final
    acknowledged = cancel_log_episodes(worker.log(), run_id)
    rows = sorted(r["episode"] for r in metrics(api, run_id)["episodes"])
    assert rows == list(range(len(rows)))
    assert acknowledged <= len(rows) <= acknowledged + 1, (rows, acknowledged)
    assert final["episodes"] == len(rows) < cfg["steps"] // HORIZON
    # The worker is free again: it takes the next run.
    nxt = create_run(api, TINY)
    assert wait_status(api, nxt, {"succeeded", "failed"}, timeout=60)["status"] == "succeeded"


def test_api_restart_while_streaming_loses_nothing(live_server: LiveServer, api, spawn_worker):
    """Kill the API mid-run and restart it on the same port and DB: the run still completes.

    The worker is a live process, so the restarted server leaves it its run with a fresh
    lease; the worker buffers through the outage and delivers everything afterwards.
    """
    cfg = {**TINY, "steps": 600}
    run_id = create_run(api, cfg)
    worker = spawn_worker()
    wait_until(lambda: get_run(api, run_id)["episodes"] >= 2, 60, 0.1, "two episodes")
    live_server.kill()
    time.sleep(3)  # the worker keeps training and buffering meanwhile
    live_server.start()
    final = wait_status(api, run_id, {"succeeded", "failed", "cancelled"}, timeout=90)
    assert final["status"] == "succeeded", (final, worker.log())
    assert final["attempts"] == 1  # not requeued: the live worker kept its run
    assert_complete(api, run_id, cfg)
    assert "retrying with backoff" in worker.log()


def test_network_outage_is_buffered_without_requeue(live_server: LiveServer, api, tmp_path):
    """The API unreachable for a few seconds (server alive): rows are buffered and delivered."""
    gate = TcpGate(live_server.port)  # the worker talks to the gate, the test to the server
    gate.open()
    cfg = {**TINY, "steps": 600}
    run_id = create_run(api, cfg)
    args = ["--heartbeat", "0.5", "--poll", "0.3"]
    worker = WorkerProc(live_server, tmp_path / "worker-gate.log", args, api=gate.url)
    try:
        wait_until(lambda: get_run(api, run_id)["episodes"] >= 2, 60, 0.1, "two episodes")
        gate.close()
        during = get_run(api, run_id)["episodes"]
        time.sleep(3)
        assert worker.alive()
        gate.open()
        final = wait_status(api, run_id, {"succeeded", "failed", "cancelled"}, timeout=60)
        assert final["status"] == "succeeded", (final, worker.log())
        assert final["attempts"] == 1, worker.log()  # no requeue: the buffered rows were delivered
        assert during < cfg["steps"] // HORIZON
        assert_complete(api, run_id, cfg)
        assert "API reachable again" in worker.log()
    finally:
        worker.kill_group()
        gate.close()


def test_failing_run_records_traceback_and_next_run_succeeds(live_server, api, spawn_worker):
    """train() raising fails the run with error text and traceback; the worker carries on."""
    # A valid TrainConfig the environment refuses: the obstacle box does not
    # reach the 2-D task's plane, so make_task raises ValueError inside train().
    bad = {**TINY, "task": "reach_obstacle_2d", "obstacle_pos": [1.3, 0.9, 0.95],
           "obstacle_size": [0.03, 0.03, 0.01]}  # fmt: skip
    bad_id = create_run(api, bad)
    good_id = create_run(api, TINY)
    spawn_worker()
    failed = wait_status(api, bad_id, {"failed", "succeeded", "cancelled"}, timeout=60)
    assert failed["status"] == "failed"
    # One line naming the original error (train() may wrap it, e.g. from its collector process).
    error = failed["error"]
    assert "\n" not in error and "ValueError: obstacle_pos/obstacle_size" in error, error
    assert "misses the plane" in error
    tb = failed["traceback"]
    assert tb.startswith("Traceback (most recent call last)"), tb
    assert "worker/core/train.py" in tb and "make_task" in tb and "misses the plane" in tb
    good = wait_status(api, good_id, {"failed", "succeeded", "cancelled"}, timeout=60)
    assert good["status"] == "succeeded", good
    assert_complete(api, good_id, TINY)


def test_sigterm_flushes_and_leaves_run_for_requeue(live_server, api, spawn_worker):
    """SIGTERM: stop at the next episode, upload rows and a checkpoint, exit 0, no finish; the
    run is given back (queued at once, not after its 60 s lease)."""
    cfg = {**TINY, "steps": 5000}
    run_id = create_run(api, cfg)
    worker = spawn_worker()
    wait_until(lambda: get_run(api, run_id)["episodes"] >= 2, 60, 0.1, "two episodes")
    worker.signal(signal.SIGTERM)
    assert worker.wait(30) == 0, worker.log()
    run = get_run(api, run_id)
    assert run["status"] == "queued" and run["worker"] is None
    rows = [r["episode"] for r in metrics(api, run_id)["episodes"]]
    assert sorted(rows) == list(range(len(rows)))
    # The final checkpoint covers every row: a resume re-creates nothing twice.
    assert checkpoint_episode(api, run_id) == len(rows)
    assert "interrupted, requeued (flushed)" in worker.log()
    # Nothing left behind: train() closed its collector process before the worker exited.
    wait_until(lambda: not worker.group_alive(), 10, 0.1, "the worker's children to exit")


def test_sigterm_to_the_process_group_leaves_run_for_requeue(live_server, api, spawn_worker):
    """SIGTERM to the worker's whole process group (``kill -- -PGID``, systemd stopping the
    service) reaches its collector process too: the collector leaves the signal to the
    worker, so the run is given back as after a SIGTERM to the worker alone, not failed."""
    run_id = create_run(api, {**TINY, "steps": 5000, "pipeline": True})
    worker = spawn_worker()
    wait_until(lambda: get_run(api, run_id)["episodes"] >= 2, 60, 0.1, "two episodes")
    assert len(worker.group_alive()) >= 2, "the worker and its collector process"
    os.killpg(worker.pid, signal.SIGTERM)
    assert worker.wait(30) == 0, worker.log()
    run = get_run(api, run_id)
    assert (run["status"], run["worker"], run["error"]) == ("queued", None, None), run
    rows = [r["episode"] for r in metrics(api, run_id)["episodes"]]
    assert sorted(rows) == list(range(len(rows)))
    assert checkpoint_episode(api, run_id) == len(rows)
    assert "interrupted, requeued (flushed)" in worker.log()
    wait_until(lambda: not worker.group_alive(), 10, 0.1, "the worker's children to exit")


def test_worker_run_flag_trains_that_run_ahead_of_the_queue(live_server, api, spawn_worker):
    """`ugarl worker --run ID` trains the queued run ID, not the queue's first, then exits."""
    first, second = create_run(api, TINY), create_run(api, {**TINY, "seed": 1})
    worker = spawn_worker("--run", str(second))
    assert worker.wait(90) == 0, worker.log()
    assert get_run(api, second)["status"] == "succeeded"
    assert_complete(api, second, {**TINY, "seed": 1})
    assert get_run(api, first)["status"] == "queued"
    # A run that is not queued any more is refused without training anything.
    again = spawn_worker("--run", str(second))
    assert again.wait(60) == 1
    assert f"run {second} is not queued any more" in again.log()
    assert get_run(api, first)["status"] == "queued"
