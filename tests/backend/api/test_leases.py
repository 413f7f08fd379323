"""Worker credential, claim leases, checkpoint digests and retry from checkpoint or scratch.

In-process app on a real SQLite file (``tests.support.app``); the worker is played by the test.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from tests.support.app import app_client
from tests.support.records import TINY, episode_row

LEASE = "X-Ugarl-Lease"


def _claim(api: TestClient, worker: str = "w", **headers: str) -> dict[str, Any]:
    resp = api.post("/worker/claim", json={"worker": worker}, headers=headers)
    assert resp.status_code == 200, resp.text
    return resp.json()


def _queue(api: TestClient, **headers: str) -> int:
    resp = api.post("/runs", json={"config": TINY}, headers=headers)
    assert resp.status_code == 201, resp.text
    return resp.json()["runs"][0]["id"]


@pytest.mark.slow
def test_workers_need_the_worker_token_and_users_the_user_token(tmp_path: Path) -> None:
    with app_client(tmp_path, token="user-token", worker_token="worker-token", leases=False) as api:
        user = {"Authorization": "Bearer user-token"}
        worker = {"Authorization": "Bearer worker-token"}
        _queue(api, **user)
        # A user token holder cannot act as a worker (claim, then upload a checkpoint) ...
        assert api.post("/worker/claim", json={"worker": "w"}, headers=user).status_code == 403
        # ... and the worker token cannot create or cancel runs.
        assert api.post("/runs", json={"config": TINY}, headers=worker).status_code == 403
        claimed = _claim(api, **worker)
        assert claimed["run"]["status"] == "running"
    # Without a worker token the user token serves both (documented default).
    with app_client(tmp_path / "default", token="user-token", leases=False) as api:
        _queue(api)
        assert _claim(api)["lease"]


@pytest.mark.slow
def test_every_call_on_a_claimed_run_needs_its_lease_and_others_change_nothing(
    tmp_path: Path,
) -> None:
    with app_client(tmp_path, leases=False) as api:
        rid = _queue(api)
        claimed = _claim(api, "w")
        lease = claimed["lease"]
        assert len(lease) >= 32
        assert "lease" not in api.get(f"/runs/{rid}").json()  # never shown to users
        before = api.get(f"/runs/{rid}").json()
        body = {"worker": "w", "episodes": [episode_row(0)]}
        calls: list[tuple[str, str, dict[str, Any]]] = [
            ("POST", f"/worker/runs/{rid}/heartbeat", {"json": {"worker": "w", "episodes": 9}}),
            ("POST", f"/worker/runs/{rid}/results", {"json": body}),
            (
                "PUT",
                f"/worker/runs/{rid}/checkpoint",
                {"params": {"episode": 1, "worker": "w"}, "content": b"x" * 100},
            ),
            ("GET", f"/worker/runs/{rid}/checkpoint", {}),
            ("POST", f"/worker/runs/{rid}/finish", {"json": {"worker": "w", "status": "failed"}}),
        ]
        for method, url, kw in calls:
            # The same worker name without the lease, then with a wrong one: refused.
            assert api.request(method, url, **kw).status_code == 403, url
            wrong = {LEASE: "x" * len(lease)}
            assert api.request(method, url, headers=wrong, **kw).status_code == 409, url
        after = api.get(f"/runs/{rid}").json()
        assert after == before  # nothing changed: status, episodes, lease expiry, checkpoint
        assert api.get(f"/runs/{rid}/metrics").json()["episodes"] == []
        # The holder's calls go through.
        ok = {LEASE: lease}
        assert api.post(f"/worker/runs/{rid}/results", json=body, headers=ok).status_code == 200
        hb = api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "w"}, headers=ok)
        assert hb.status_code == 200 and not hb.json()["lost"]
        # A second claim (after a requeue) gets a new lease; the old one stops working.
        fin = {"worker": "w", "status": "cancelled"}
        assert api.post(f"/worker/runs/{rid}/finish", json=fin, headers=ok).status_code == 200
        assert api.post(f"/worker/runs/{rid}/finish", json=fin, headers=ok).status_code == 200
        assert api.post(f"/runs/{rid}/retry").status_code == 200
        again = _claim(api, "w")
        assert again["lease"] != lease
        old = api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "w"}, headers=ok)
        assert old.status_code == 409


def _upload(api: TestClient, rid: int, lease: str, episode: int, data: bytes) -> dict[str, Any]:
    resp = api.put(
        f"/worker/runs/{rid}/checkpoint",
        params={"episode": episode, "worker": "w"},
        content=data,
        headers={LEASE: lease},
    )
    assert resp.status_code == 200, resp.text
    return resp.json()


def _checkpoint_files(tmp: Path) -> list[Path]:
    return sorted((tmp / "data").glob("run-*/ckpt-*.bin"))


def test_checkpoint_size_and_checksum_are_recorded_and_checked_at_download(
    tmp_path: Path,
) -> None:
    data = bytes(range(256)) * 40
    with app_client(tmp_path, leases=False) as api:
        rid = _queue(api)
        lease = _claim(api)["lease"]
        stored = _upload(api, rid, lease, 2, data)
        assert stored["bytes"] == len(data)
        assert stored["sha256"] == hashlib.sha256(data).hexdigest()
        got = api.get(f"/worker/runs/{rid}/checkpoint", headers={LEASE: lease})
        assert got.status_code == 200 and got.content == data
        assert got.headers["X-Checkpoint-Sha256"] == hashlib.sha256(data).hexdigest()
        # Same size, one byte flipped on disk: the download is refused and the run fails
        # with an error that names the checkpoint.
        (path,) = _checkpoint_files(tmp_path)
        raw = bytearray(path.read_bytes())
        raw[100] ^= 0xFF
        path.write_bytes(bytes(raw))
        bad = api.get(f"/worker/runs/{rid}/checkpoint", headers={LEASE: lease})
        assert bad.status_code == 410, bad.text
        run = api.get(f"/runs/{rid}").json()
        assert run["status"] == "failed"
        assert "checkpoint at episode 2" in run["error"] and "checksum" in run["error"]
        assert run["checkpoint_episode"] == 2  # kept, so the error and the UI can name it


@pytest.mark.slow
def test_a_missing_checkpoint_fails_the_run_then_retry_from_scratch_clears_its_rows(
    tmp_path: Path,
) -> None:
    with app_client(tmp_path, leases=False) as api:
        rid = _queue(api)
        lease = _claim(api)["lease"]
        ok = {LEASE: lease}
        rows = {"worker": "w", "episodes": [episode_row(i) for i in range(3)]}
        assert api.post(f"/worker/runs/{rid}/results", json=rows, headers=ok).status_code == 200
        _upload(api, rid, lease, 3, b"checkpoint bytes")
        # The worker stops; its lease is requeued by a retry after a cancel.
        fin = {"worker": "w", "status": "cancelled"}
        assert api.post(f"/worker/runs/{rid}/finish", json=fin, headers=ok).status_code == 200
        for path in _checkpoint_files(tmp_path):
            path.unlink()
        # Retry from the checkpoint: refused at once, the file is gone (nothing changes).
        resp = api.post(f"/runs/{rid}/retry", json={"from": "checkpoint"})
        assert resp.status_code == 409 and "checkpoint at episode 3" in resp.text
        assert api.get(f"/runs/{rid}").json()["status"] == "cancelled"
        # A checkpoint that vanishes after the claim: the download fails the run, naming it.
        assert api.post(f"/runs/{rid}/retry", json={"from": "scratch"}).status_code == 200
        run = api.get(f"/runs/{rid}").json()
        assert (run["status"], run["episodes"], run["checkpoint_episode"]) == ("queued", 0, None)
        assert api.get(f"/runs/{rid}/metrics").json()["episodes"] == []
        claimed = _claim(api)
        assert claimed["checkpoint"] is None  # from scratch: nothing promised
        lease = claimed["lease"]
        _upload(api, rid, lease, 2, b"second checkpoint")
        for path in _checkpoint_files(tmp_path):
            path.unlink()
        gone = api.get(f"/worker/runs/{rid}/checkpoint", headers={LEASE: lease})
        assert gone.status_code == 410
        run = api.get(f"/runs/{rid}").json()
        assert run["status"] == "failed" and "checkpoint at episode 2" in run["error"]
        assert "missing" in run["error"]
        assert api.post(f"/runs/{rid}/retry", json={"from": "bogus"}).status_code == 422
