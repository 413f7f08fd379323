"""``ugarl serve --executor ray`` on a real multi-node Ray cluster on this machine.

The cluster is Ray's own test utility (``ray.cluster_utils.Cluster``): a head without CPUs
and two worker nodes, small object stores, no dashboard. Its token authentication is off
for this throwaway cluster only (``enable_token_auth=False`` sets ``RAY_AUTH_MODE=disabled``
in this process, which the server subprocess inherits). The tests stop only what they
started: ``cluster.shutdown()``, never ``ray stop``.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from ray.cluster_utils import Cluster

from tests.support.records import HORIZON
from tests.support.server import REPO, LiveServer, wait_until

# Tests the executor, not the store: once, on SQLite (tests/backend/conftest.py).
pytestmark = pytest.mark.single_store

TOKEN = "ray-test-token"
MiB = 1024 * 1024
#: A run of a few seconds: small networks, an evaluation and a checkpoint every 2 episodes.
SMALL: dict[str, Any] = {
    "task": "reach_2d",
    "critic": "nn",
    "steps": 300,
    "hidden": 32,
    "batch_size": 32,
    "updates_per_cycle": 10,
    "n_candidates": 16,
    "grid_size": 4,
    "eval_every": 2,
    "eval_episodes": 1,
    "checkpoint_every": 2,
}
LEASE_SECONDS = 4.0
CANCEL_GRACE_SECONDS = 10.0


@pytest.fixture(scope="module")
def cluster() -> Iterator[Cluster]:
    """A head (no CPUs: runs go to the workers) and two 2-CPU worker nodes."""
    # Loopback only: Ray would otherwise announce (and talk over) the machine's LAN address.
    store = {"object_store_memory": 80 * MiB, "node_ip_address": "127.0.0.1"}
    c = Cluster(
        initialize_head=True,
        head_node_args={"num_cpus": 0, "include_dashboard": False, **store},
        enable_token_auth=False,
    )
    try:
        for _ in range(2):
            c.add_node(num_cpus=2, **store)
        c.wait_for_nodes()
        yield c
    finally:
        c.shutdown()


class RayServer(LiveServer):
    """``ugarl serve --executor ray --ray-address ...`` (the one harness, tests/support)."""

    def __init__(self, tmp: Path, address: str) -> None:
        env = {
            "UGARL_LEASE_SECONDS": str(LEASE_SECONDS),
            "UGARL_RAY_CANCEL_GRACE_SECONDS": str(CANCEL_GRACE_SECONDS),
            "UGARL_BATCH_SECONDS": "0.5",
        }
        args = ["--executor", "ray", "--ray-address", address]
        super().__init__(tmp, token=TOKEN, env=env, args=args)
        self.start()
        self.api = self.client()
        wait_until(
            lambda: self.health()["connected"], 60, what="the Ray executor to join the cluster"
        )

    def run(self, run_id: int) -> dict[str, Any]:
        resp = self.api.get(f"/runs/{run_id}")
        resp.raise_for_status()
        return resp.json()

    def health(self) -> dict[str, Any]:
        return self.api.get("/health").json()["executor"]

    def stop(self, *args: Any, **kw: Any) -> int | None:
        self.api.close()
        return super().stop(*args, timeout=60)


def wait_for(pred: Any, timeout: float, what: str, interval: float = 0.2) -> Any:
    return wait_until(pred, timeout, interval=interval, what=what)


@pytest.fixture
def server(cluster: Cluster, tmp_path: Path) -> Iterator[RayServer]:
    s = RayServer(tmp_path, cluster.address)
    try:
        yield s
    finally:
        s.stop()


def assert_contiguous(server: RayServer, run_id: int, steps: int) -> list[dict[str, Any]]:
    """Episode rows 0..E-1 exactly once, with env steps increasing by one episode each."""
    rows = server.api.get(f"/runs/{run_id}/metrics", params={"since": 0}).json()["episodes"]
    episodes = [r["episode"] for r in rows]
    expected = steps // HORIZON
    assert sorted(episodes) == list(range(expected)), f"run {run_id}: episode rows {episodes}"
    env_steps = [r["env_steps"] for r in sorted(rows, key=lambda r: r["episode"])]
    assert env_steps == [HORIZON * (i + 1) for i in range(expected)]
    return rows


def worker_node_ids(cluster: Cluster) -> set[str]:
    return {n.node_id for n in cluster.worker_nodes}


@pytest.mark.slow
def test_sweep_of_four_runs_succeeds_within_the_clusters_cpus(
    cluster: Cluster, server: RayServer
) -> None:
    resp = server.api.post(
        "/sweeps", json={"name": "ray", "base": SMALL, "grid": {"seed": [0, 1, 2, 3]}}
    )
    assert resp.status_code == 201, resp.text
    ids = [r["id"] for r in resp.json()["runs"]]
    assert len(ids) == 4
    health = server.health()
    assert health["kind"] == "ray" and health["nodes"] == 3
    assert health["resources"]["total"]["CPU"] == 4

    most_running = 0

    def all_done() -> bool:
        nonlocal most_running
        runs = [server.run(i) for i in ids]
        assert "scheduler pass failed" not in server.log(), server.log()
        most_running = max(most_running, sum(r["status"] == "running" for r in runs))
        assert not any(r["status"] in ("failed", "cancelled") for r in runs), server.log()
        return all(r["status"] == "succeeded" for r in runs)

    wait_for(all_done, 150, "the sweep to finish", interval=0.3)
    # pipeline=True asks for 2 CPUs: two 2-CPU nodes train at most two runs at a time.
    assert 1 <= most_running <= 2
    nodes = worker_node_ids(cluster)
    for run_id in ids:
        run = server.run(run_id)
        assert run["attempts"] == 1
        assert run["node_id"] in nodes, run
        assert run["node_ip"] == "127.0.0.1" and run["task_id"] and run["worker"]
        assert_contiguous(server, run_id, SMALL["steps"])
    # Every task ended, so the cluster's CPUs are free again.
    wait_for(lambda: server.health()["tasks"] == {"running": 0, "waiting": 0}, 10, "idle tasks")


@pytest.mark.slow
def test_cancel_stops_the_ray_task_within_the_grace_period(
    cluster: Cluster, server: RayServer
) -> None:
    resp = server.api.post("/runs", json={"config": {**SMALL, "steps": 20_000}})
    assert resp.status_code == 201, resp.text
    run_id = resp.json()["runs"][0]["id"]
    wait_for(lambda: server.run(run_id)["episodes"] >= 2, 90, "the run to train")
    assert server.health()["tasks"]["running"] == 1

    t0 = time.monotonic()
    assert server.api.post(f"/runs/{run_id}/cancel").status_code == 200

    def cancelled_and_gone() -> bool:
        run = server.run(run_id)
        tasks = server.health()["tasks"]
        return run["status"] == "cancelled" and tasks == {"running": 0, "waiting": 0}

    wait_for(cancelled_and_gone, CANCEL_GRACE_SECONDS + 5, "the run to be cancelled")
    elapsed = time.monotonic() - t0
    assert elapsed < CANCEL_GRACE_SECONDS, f"cancelled after {elapsed:.1f} s"
    # Ray gave the task's CPUs back: the task is gone, not just the run's status.
    wait_for(
        lambda: server.health()["resources"]["available"].get("CPU") == 4,
        10,
        "the task's CPUs to be released",
    )
    run = server.run(run_id)
    assert run["episodes"] < 20_000 // HORIZON


@pytest.mark.slow
def test_a_dead_node_s_run_resumes_from_its_checkpoint_on_the_other_node(
    cluster: Cluster, server: RayServer
) -> None:
    steps = 1_200
    resp = server.api.post("/runs", json={"config": {**SMALL, "steps": steps}})
    assert resp.status_code == 201, resp.text
    run_id = resp.json()["runs"][0]["id"]

    def trained_past_a_checkpoint() -> dict[str, Any] | None:
        run = server.run(run_id)
        ok = run["status"] == "running" and (run["checkpoint_episode"] or 0) >= 4
        return run if ok else None

    first = wait_for(trained_past_a_checkpoint, 90, "a checkpoint of the first attempt")
    node = next(n for n in cluster.worker_nodes if n.node_id == first["node_id"])
    cluster.remove_node(node, allow_graceful=False)
    try:

        def second_attempt() -> dict[str, Any] | None:
            run = server.run(run_id)
            return run if run["attempts"] == 2 and run["status"] == "running" else None

        second = wait_for(second_attempt, 60, "the run to be requeued and claimed again")
        # Resumed, not restarted: the new attempt starts at the stored checkpoint.
        assert second["checkpoint_episode"] is not None and second["checkpoint_episode"] >= 4
        assert second["node_id"] != first["node_id"]
        assert second["node_id"] in worker_node_ids(cluster)
        assert second["task_id"] != first["task_id"]

        done = wait_for(
            lambda: (r := server.run(run_id))["status"] in ("succeeded", "failed") and r,
            120,
            "the resumed run to finish",
        )
        assert done["status"] == "succeeded", done
        assert done["attempts"] == 2
        assert_contiguous(server, run_id, steps)
        assert f"resuming from checkpoint at episode {second['checkpoint_episode']}" in server.log()
    finally:
        cluster.add_node(num_cpus=2, object_store_memory=80 * MiB, node_ip_address="127.0.0.1")


@pytest.mark.slow
def test_the_local_executor_and_the_server_never_import_ray() -> None:
    code = (
        "import sys, backend.serve, backend.app, backend.executors.local, ugarl.main\n"
        "assert 'ray' not in sys.modules, sorted(m for m in sys.modules if m.startswith('ray'))"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    subprocess.run([sys.executable, "-c", code], cwd=REPO, env=env, check=True, timeout=120)
