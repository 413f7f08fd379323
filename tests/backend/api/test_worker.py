"""The worker protocol: atomic claims, leases, idempotent results, checkpoints, finish."""

from __future__ import annotations

import json
import socket
import subprocess
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterator
from typing import Any

import httpx
import numpy as np
import pytest

from tests.support.records import create_runs, episode_row, eval_row
from tests.support.server import LiveServer
from worker.contract.compat import vocabulary
from worker.contract.grids import encode_grid_values
from worker.contract.protocol import CONFIG_VOCABULARY_HEADER
from worker.contract.records import LEASE_HEADER

StartServer = Callable[..., LiveServer]


def claim(api: httpx.Client, worker: str) -> dict[str, Any] | None:
    resp = api.post("/worker/claim", json={"worker": worker})
    if resp.status_code == 204:
        return None
    assert resp.status_code == 200, resp.text
    return resp.json()


def results(api: httpx.Client, rid: int, worker: str, **batch: Any) -> httpx.Response:
    return api.post(f"/worker/runs/{rid}/results", json={"worker": worker, **batch})


def _drain(api: httpx.Client) -> None:
    """Cancel what a test left queued, so the next test's claims get its own runs."""
    for run in api.get("/runs", params={"status": "queued", "limit": 1000}).json()["runs"]:
        api.post(f"/runs/{run['id']}/cancel")


@pytest.fixture(scope="module")
def wserver(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """One server for the protocol tests that need no special lease settings."""
    server = LiveServer(
        tmp_path_factory.mktemp("worker"), env={"UGARL_MAX_CHECKPOINT_BYTES": "100000"}
    )
    server.start()
    yield server
    server.stop()


@pytest.fixture
def api(wserver: LiveServer) -> Iterator[httpx.Client]:
    """A client of ``wserver`` that starts and ends with an empty queue."""
    with wserver.client() as client:
        _drain(client)
        yield client
        _drain(client)


@pytest.fixture(scope="module")
def lease_server(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """Leases of 1 s checked every 0.2 s; two attempts per run."""
    env = {
        "UGARL_LEASE_SECONDS": "1",
        "UGARL_LEASE_CHECK_SECONDS": "0.2",
        "UGARL_MAX_ATTEMPTS": "2",
    }
    server = LiveServer(tmp_path_factory.mktemp("lease"), env=env)
    server.start()
    yield server
    server.stop()


def wait_for(pred: Callable[[], Any], timeout: float = 10.0) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if value := pred():
            return value
        time.sleep(0.1)
    pytest.fail("timed out")


@pytest.mark.slow
def test_claim_is_atomic_under_concurrency(api: httpx.Client, wserver: LiveServer) -> None:
    server = wserver
    runs = create_runs(api, 40)
    claimed: list[tuple[str, int]] = []
    errors: list[str] = []
    lock = threading.Lock()
    barrier = threading.Barrier(12)

    def claimer(i: int) -> None:
        name = f"host:{i}"
        with server.client() as api:
            barrier.wait()
            while True:
                resp = api.post("/worker/claim", json={"worker": name})
                if resp.status_code == 204:
                    return
                if resp.status_code != 200:
                    errors.append(f"{resp.status_code} {resp.text}")
                    return
                body = resp.json()
                assert body["run"]["worker"] == name
                with lock:
                    claimed.append((name, body["run"]["id"]))

    threads = [threading.Thread(target=claimer, args=(i,)) for i in range(12)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(60)
    assert not errors
    counts = Counter(rid for _, rid in claimed)
    assert sorted(counts) == sorted(r["id"] for r in runs)  # every run claimed ...
    assert set(counts.values()) == {1}  # ... exactly once
    with server.client() as api:
        for name, rid in claimed:
            run = api.get(f"/runs/{rid}").json()
            assert (run["status"], run["worker"], run["attempts"]) == ("running", name, 1)


def test_claim_order_and_empty_queue(api: httpx.Client) -> None:
    assert api.post("/worker/claim", json={"worker": "w"}).status_code == 204
    runs = create_runs(api, 3)
    got = [claim(api, "w") for _ in range(3)]
    assert [g["run"]["id"] for g in got] == [r["id"] for r in runs]  # oldest first
    assert all(g["checkpoint"] is None for g in got)
    assert got[0]["run"]["started_at"] is not None
    assert got[0]["run"]["lease_expires_at"] is not None
    assert claim(api, "w") is None


def test_a_worker_is_handed_only_runs_its_code_reads(api: httpx.Client) -> None:
    """A worker of older code (without ``learner_masks``, without the ``svi`` critic) gets the
    oldest run it can read, the field it lacks left out; the runs that need what it lacks stay
    queued, uncharged, for a worker that reads them."""
    older = vocabulary()
    del older["learner_masks"]
    older["critic"] = [c for c in older["critic"] or [] if c != "svi"]
    old = {CONFIG_VOCABULARY_HEADER: json.dumps(older)}
    (row,) = create_runs(api, 1, config={"critic": "mc_dropout", "learner_masks": "row"})
    (svi,) = create_runs(api, 1, config={"critic": "svi"})
    (plain,) = create_runs(api, 1)
    got = api.post("/worker/claim", json={"worker": "old"}, headers=old)
    assert got.status_code == 200, got.text
    run = got.json()["run"]
    assert run["id"] == plain["id"] and "learner_masks" not in run["config"]
    assert run["config"]["critic"] == plain["config"]["critic"]
    assert api.post("/worker/claim", json={"worker": "old"}, headers=old).status_code == 204
    for r in (row, svi):
        stored = api.get(f"/runs/{r['id']}").json()
        assert (stored["status"], stored["attempts"], stored["started_at"]) == ("queued", 0, None)
    asked = api.post("/worker/claim", json={"worker": "old", "run_id": svi["id"]}, headers=old)
    assert asked.status_code == 409 and "critic='svi'" in asked.json()["detail"]
    # This code's worker reads them all, oldest first, its config whole.
    new = {CONFIG_VOCABULARY_HEADER: json.dumps(vocabulary())}
    first = api.post("/worker/claim", json={"worker": "new"}, headers=new).json()["run"]
    assert first["id"] == row["id"] and first["config"]["learner_masks"] == "row"
    # A worker that does not say (older than the header) is handed any run, as before.
    assert claim(api, "any")["run"]["id"] == svi["id"]  # type: ignore[index]
    bad = api.post(
        "/worker/claim", json={"worker": "x"}, headers={CONFIG_VOCABULARY_HEADER: '{"Bad": null}'}
    )
    assert bad.status_code == 422
    assert bad.json()["detail"][0]["loc"] == ["header", CONFIG_VOCABULARY_HEADER]


def test_heartbeat_extends_lease_and_reports_cancel_and_loss(api: httpx.Client) -> None:
    (run,) = create_runs(api, 1)
    rid = run["id"]
    first = claim(api, "w1")["run"]
    hb = api.post(
        f"/worker/runs/{rid}/heartbeat", json={"worker": "w1", "env_steps": 150, "episodes": 3}
    )
    assert hb.status_code == 200
    body = hb.json()
    assert body["cancelled"] is False and body["lost"] is False
    assert body["lease_expires_at"] > first["lease_expires_at"]
    now = api.get(f"/runs/{rid}").json()
    assert (now["env_steps"], now["episodes"]) == (150, 3)

    other = api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "intruder"}).json()
    assert other["lost"] is True
    assert api.get(f"/runs/{rid}").json()["worker"] == "w1"  # unchanged

    assert api.post(f"/runs/{rid}/cancel").json()["cancel_requested"] is True
    hb = api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "w1"}).json()
    assert hb["cancelled"] is True and hb["lost"] is False
    done = api.post(f"/worker/runs/{rid}/finish", json={"worker": "w1", "status": "cancelled"})
    assert done.json()["status"] == "cancelled"

    assert api.post("/worker/runs/999999/heartbeat", json={"worker": "w1"}).status_code == 404


def test_delete_running_needs_cancel_first(api: httpx.Client) -> None:
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    assert api.delete(f"/runs/{rid}").status_code == 409
    assert api.post(f"/runs/{rid}/retry").status_code == 409
    api.post(f"/runs/{rid}/cancel")
    assert api.delete(f"/runs/{rid}").status_code == 204
    # The worker learns at its next call that the run is gone.
    assert api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "w"}).status_code == 404


@pytest.mark.slow
def test_lease_expiry_requeues_then_fails_after_max_attempts(lease_server: LiveServer) -> None:
    with lease_server.client() as api:
        (run,) = create_runs(api, 1)
        rid = run["id"]
        assert claim(api, "dead-1")["run"]["attempts"] == 1
        # No heartbeat: the periodic check requeues it.
        requeued = wait_for(
            lambda: (r := api.get(f"/runs/{rid}").json())["status"] == "queued" and r
        )
        assert requeued["worker"] is None and requeued["attempts"] == 1

        # The stale worker's lease ended: its heartbeat, results and finish are refused.
        hb = api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "dead-1"})
        assert hb.status_code == 409
        assert results(api, rid, "dead-1", episodes=[episode_row(0)]).status_code == 409
        fin = api.post(
            f"/worker/runs/{rid}/finish", json={"worker": "dead-1", "status": "succeeded"}
        )
        assert fin.status_code == 409

        assert claim(api, "dead-2")["run"]["attempts"] == 2
        failed = wait_for(lambda: (r := api.get(f"/runs/{rid}").json())["status"] == "failed" and r)
        assert "max_attempts=2" in failed["error"]
        assert "lease expired" in failed["error"]
        assert failed["finished_at"] is not None
        assert claim(api, "w3") is None


@pytest.mark.slow
def test_expired_lease_is_requeued_on_claim(start_server: StartServer) -> None:
    # The periodic check is effectively off: the claim itself must notice the expiry.
    server = start_server(env={"UGARL_LEASE_SECONDS": "0.5", "UGARL_LEASE_CHECK_SECONDS": "3600"})
    with server.client() as api:
        (run,) = create_runs(api, 1)
        claim(api, "dead")
        time.sleep(0.8)
        again = claim(api, "alive")
        assert again["run"]["id"] == run["id"]
        assert again["run"]["attempts"] == 2
        assert again["run"]["worker"] == "alive"


@pytest.mark.slow
def test_heartbeats_keep_a_run(lease_server: LiveServer) -> None:
    with lease_server.client() as api:
        (run,) = create_runs(api, 1)
        rid = run["id"]
        claim(api, "w")
        for _ in range(8):  # 2 s, twice the lease
            assert (
                api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "w"}).json()["lost"]
                is False
            )
            time.sleep(0.25)
        assert api.get(f"/runs/{rid}").json()["status"] == "running"


def test_result_upload_is_idempotent(api: httpx.Client) -> None:
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    batch = {
        "episodes": [episode_row(e) for e in range(10)],
        "evaluations": [eval_row(0, 5, 300, 0.25), eval_row(1, 10, 550, 0.5)],
    }
    for _ in range(2):  # a retried upload
        resp = results(api, rid, "w", **batch)
        assert resp.json() == {"episodes": 10, "evaluations": 2, "grids": 0}
    m = api.get(f"/runs/{rid}/metrics").json()
    assert [r["episode"] for r in m["episodes"]] == list(range(10))
    assert [r["epoch"] for r in m["evaluations"]] == [0, 1]
    assert m["episodes"][3] == episode_row(3)  # every key kept as uploaded

    # Overlapping batch: 5..14 with new values; 0..4 untouched, 5..14 replaced.
    resp = results(api, rid, "w", episodes=[episode_row(e, success=0.75) for e in range(5, 15)])
    assert resp.status_code == 200
    m = api.get(f"/runs/{rid}/metrics").json()
    assert [r["episode"] for r in m["episodes"]] == list(range(15))
    assert [r["success"] for r in m["episodes"][5:]] == [0.75] * 10
    assert m["episodes"][4]["success"] == episode_row(4)["success"]

    run = api.get(f"/runs/{rid}").json()
    assert (run["episodes"], run["env_steps"], run["latest_test_success"]) == (15, 750, 0.5)

    since = api.get(f"/runs/{rid}/metrics", params={"since": 12}).json()
    assert [r["episode"] for r in since["episodes"]] == [12, 13, 14]
    assert since["evaluations"] == []
    assert [
        r["epoch"]
        for r in api.get(f"/runs/{rid}/metrics", params={"since": 10}).json()["evaluations"]
    ] == [1]


def test_non_finite_metrics_are_stored_as_null(api: httpx.Client) -> None:
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    body = (
        '{"worker": "w", "episodes": [{"episode": 0, "env_steps": 50, "critic_loss": NaN, '
        '"return": -Infinity, "q_mean": 1.0, "extra": [NaN, 1]}]}'
    )
    resp = api.post(
        f"/worker/runs/{rid}/results", content=body, headers={"content-type": "application/json"}
    )
    assert resp.status_code == 200, resp.text
    (row,) = api.get(f"/runs/{rid}/metrics").json()["episodes"]
    assert row["critic_loss"] is None and row["return"] is None and row["extra"] == [None, 1]


def test_grids_upload_and_read(api: httpx.Client) -> None:
    rng = np.random.default_rng(1)
    a = rng.random((4, 6), dtype=np.float32)
    b = rng.random((4, 6), dtype=np.float32)
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    common = {
        "shape": [4, 6],
        "extent": [1.0, 1.5, 0.5, 1.0],
        "height": 0.42,
        "initial_pos": [1.3, 0.7],
        "goal": None,
        "obstacle": [1.2, 1.3, 0.8, 0.9],
    }
    grids = [
        {"episode": 0, **common, "values_b64": encode_grid_values(a)},
        {"episode": 1, **common, "values": b.tolist()},
    ]
    assert results(api, rid, "w", grids=grids).json()["grids"] == 2
    assert results(api, rid, "w", grids=grids).json()["grids"] == 2  # idempotent

    index = api.get(f"/runs/{rid}/grids").json()["grids"]
    assert index == [{"episode": 0, "shape": [4, 6]}, {"episode": 1, "shape": [4, 6]}]
    g0 = api.get(f"/runs/{rid}/grids/0").json()
    np.testing.assert_array_equal(np.asarray(g0["values"], dtype=np.float32), a)
    assert g0["obstacle"] == common["obstacle"] and g0["height"] == 0.42 and g0["goal"] is None
    full = api.get(f"/runs/{rid}/grids", params={"full": 1}).json()["grids"]
    np.testing.assert_array_equal(np.asarray(full[1]["values"], dtype=np.float32), b)
    b64 = api.get(f"/runs/{rid}/grids/1", params={"encoding": "b64"}).json()
    assert b64["values_b64"] == encode_grid_values(b)
    assert api.get(f"/runs/{rid}/grids/7").status_code == 404

    bad = results(api, rid, "w", grids=[{**grids[1], "episode": 2, "values": [[1.0, 2.0]]}])
    assert bad.status_code == 422
    assert bad.json()["detail"][0]["loc"] == ["body", "grids", 0, "values"]
    bad = results(api, rid, "w", grids=[{**grids[0], "episode": 2, "values_b64": "AAAA"}])
    assert bad.status_code == 422
    assert bad.json()["detail"][0]["loc"] == ["body", "grids", 0, "values_b64"]
    bad = results(api, rid, "w", grids=[{**grids[0], "shape": [4, 100_000]}])
    assert bad.status_code == 422
    assert api.get(f"/runs/{rid}/grids").json()["grids"] == index  # nothing stored


def test_checkpoint_upload_download_and_resume(api: httpx.Client, wserver: LiveServer) -> None:
    server = wserver
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    url = f"/worker/runs/{rid}/checkpoint"
    assert api.get(url).status_code == 404
    results(api, rid, "w", episodes=[episode_row(e) for e in range(20)],
            evaluations=[eval_row(0, 10, 550, 0.3), eval_row(1, 20, 1050, 0.6)])  # fmt: skip

    blob1 = bytes(range(256)) * 40
    resp = api.put(url, params={"episode": 10, "worker": "w"}, content=blob1)
    assert resp.status_code == 200, resp.text
    got = api.get(url)
    assert got.content == blob1 and got.headers["X-Checkpoint-Episode"] == "10"

    folder = server.data_dir / f"run-{rid}"
    stored = list(folder.iterdir())
    assert len(stored) == 1 and stored[0].name.startswith("ckpt-000000010-")

    blob2 = b"newer" * 1000
    assert api.put(url, params={"episode": 15, "worker": "w"}, content=blob2).status_code == 200
    assert api.get(url).content == blob2
    assert len(list(folder.iterdir())) == 1  # the old one is removed

    # Older than the stored checkpoint, wrong worker, too large, empty: refused, nothing changes.
    assert api.put(url, params={"episode": 5, "worker": "w"}, content=b"old").status_code == 409
    assert api.put(url, params={"episode": 20, "worker": "x"}, content=b"x").status_code == 409
    huge = b"z" * 200_000
    assert api.put(url, params={"episode": 20, "worker": "w"}, content=huge).status_code == 413
    assert api.put(url, params={"episode": 20, "worker": "w"}, content=b"").status_code == 422
    assert api.get(url).content == blob2
    (only,) = folder.iterdir()  # no partial uploads left behind
    assert only.name.startswith("ckpt-000000015-")

    # The worker dies; a retry resumes from episode 15: later rows are dropped.
    failed = {"worker": "w", "status": "failed", "error": "boom"}
    assert api.post(f"/worker/runs/{rid}/finish", json=failed).status_code == 200
    assert api.post(f"/runs/{rid}/retry").json()["status"] == "queued"
    again = claim(api, "w2")
    assert again["checkpoint"] == {"episode": 15}
    assert again["run"]["episodes"] == 15 and again["run"]["env_steps"] == 750
    m = api.get(f"/runs/{rid}/metrics").json()
    assert [r["episode"] for r in m["episodes"]] == list(range(15))
    assert [r["epoch"] for r in m["evaluations"]] == [0]  # episode 10 <= 15; 20 > 15 dropped
    assert again["run"]["latest_test_success"] == 0.3

    # Deleting the run removes its files.
    api.post(f"/runs/{rid}/cancel")
    assert api.delete(f"/runs/{rid}").status_code == 204
    assert not folder.exists()


def test_checkpoint_paths_cannot_escape(api: httpx.Client, wserver: LiveServer) -> None:
    server = wserver
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    # The run id is an int path parameter; traversal attempts never reach the disk.
    for path in (
        "/worker/runs/..%2F..%2Fetc%2Fpasswd/checkpoint",
        f"/worker/runs/{rid}%2F..%2F..%2Fx/checkpoint",
        "/worker/runs/-1/checkpoint",
    ):
        assert api.put(path, params={"episode": 1}, content=b"x").status_code in (404, 422)
        assert api.get(path).status_code in (404, 422)
    # A hostile worker name is only compared, never used in a path.
    resp = api.put(
        f"/worker/runs/{rid}/checkpoint",
        params={"episode": 1, "worker": "../../../../tmp/pwn"},
        content=b"x",
    )
    assert resp.status_code == 409
    resp = api.put(f"/worker/runs/{rid}/checkpoint", params={"episode": 1}, content=b"data")
    assert resp.status_code == 200
    outside = [f for f in server.tmp.rglob("*") if f.is_file() and "ckpt-" in f.name]
    assert len(outside) == 1
    assert outside[0].resolve().is_relative_to(server.data_dir.resolve())
    assert outside[0].parent.name == f"run-{rid}"
    assert api.get(f"/worker/runs/{rid}/checkpoint").content == b"data"


def test_finish_is_idempotent_and_guarded(api: httpx.Client) -> None:
    (run,) = create_runs(api, 1)
    rid = run["id"]
    claim(api, "w")
    body = {"worker": "w", "status": "succeeded"}
    assert (
        api.post(f"/worker/runs/{rid}/finish", json={**body, "worker": "other"}).status_code == 409
    )
    first = api.post(f"/worker/runs/{rid}/finish", json=body)
    assert first.status_code == 200 and first.json()["status"] == "succeeded"
    second = api.post(f"/worker/runs/{rid}/finish", json=body)  # a retried request
    assert second.status_code == 200 and second.json()["finished_at"] == first.json()["finished_at"]
    assert (
        api.post(f"/worker/runs/{rid}/finish", json={**body, "status": "failed"}).status_code == 409
    )
    assert results(api, rid, "w", episodes=[episode_row(0)]).status_code == 409


def dead_local_worker() -> str:
    """The ``host:pid`` name of a worker process of this machine that has exited."""
    proc = subprocess.Popen([sys.executable, "-c", "pass"])
    proc.wait()
    return f"{socket.gethostname()}:{proc.pid}"


@pytest.mark.slow
def test_restart_requeues_the_runs_of_workers_that_are_gone(start_server: StartServer) -> None:
    server = start_server()
    dead, remote = dead_local_worker(), "another-host:4242"
    with server.client() as api:
        runs = create_runs(api, 3)
        claim(api, dead)
        claim(api, dead)
        lease = claim(api, remote)["lease"]
        api.post(f"/runs/{runs[1]['id']}/cancel")  # cancel requested, worker never answered
        lease_before = api.get(f"/runs/{runs[2]['id']}").json()["lease_expires_at"]
    assert server.stop() == 0
    server.start()
    with server.client() as api:
        first, second, third = (api.get(f"/runs/{r['id']}").json() for r in runs)
        # The remote worker may still be training: it keeps its run, with a fresh lease.
        beat = api.post(
            f"/worker/runs/{runs[2]['id']}/heartbeat",
            json={"worker": remote, "env_steps": 0, "episodes": 0},
            headers={LEASE_HEADER: lease},  # the remote worker kept it through the restart
        )
    assert (first["status"], first["worker"], first["attempts"]) == ("queued", None, 0)
    assert second["status"] == "cancelled"
    assert (third["status"], third["worker"]) == ("running", remote)
    assert third["lease_expires_at"] >= lease_before
    assert beat.status_code == 200, beat.text
    assert beat.json()["lost"] is False and beat.json()["cancelled"] is False
