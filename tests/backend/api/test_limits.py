"""Bounds and edge cases of issue 21 (items 2-5 and 7) on a real server.

- a study request names at most ``max_study_seeds`` seeds (the largest allowed one stays far
  under 200 MiB of server memory), and its launch at most ``max_sweep_runs`` runs;
- integers reaching SQL are 64-bit (a larger ``run_id`` is a 422, not a 500);
- CSV header cells and cells with whitespace before a formula sign are neutralised;
- a worker stopped by a signal gives its run back at once (``release``);
- a JSON body with a UTF-8 byte order mark is refused;
- a checkpoint download answered 410 ends the worker's run cleanly, without "lease lost".
"""

from __future__ import annotations

import csv
import io
import subprocess
from pathlib import Path

import httpx
import pytest

from tests.support.records import TINY, create_runs, episode_row
from tests.support.server import REPO, LiveServer, ugarl_command, wait_until

MiB = 1024 * 1024


def _status_kb(pid: int, field: str) -> int:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith(field + ":"):
            return int(line.split()[1])
    raise AssertionError(f"no {field} in /proc/{pid}/status")


@pytest.mark.slow
def test_a_study_request_names_at_most_max_study_seeds(start_server) -> None:
    server: LiveServer = start_server(env={"UGARL_MAX_SWEEP_RUNS": "5"})
    with server.client() as api:
        limits = api.get("/health").json()["limits"]
        assert limits["max_study_seeds"] == 1000
        too_many = api.get("/studies/paper", params={"seeds": "0:5000"}, timeout=60)
        assert too_many.status_code == 422, too_many.text[:300]
        (err,) = too_many.json()["detail"]
        assert err["loc"] == ["query", "seeds"] and "max_study_seeds=1000" in err["msg"]
        # The largest allowed request: its peak (the process's high-water mark) stays bounded.
        assert server.proc is not None
        pid = server.proc.pid
        before = _status_kb(pid, "VmRSS")
        ok = api.get("/studies/paper", params={"seeds": "0:1000"}, timeout=120)
        assert ok.status_code == 200, ok.text[:300]
        assert (_status_kb(pid, "VmHWM") - before) * 1024 < 200 * MiB
        # Launch: the seed cap, then max_sweep_runs over every run it would queue.
        resp = api.post("/studies/paper/launch", params={"seeds": "0:1001"})
        assert resp.status_code == 422 and "max_study_seeds" in resp.text
        resp = api.post("/studies/paper/launch", params={"only": "fig3a", "seeds": "0:6"})
        assert resp.status_code == 422, resp.text[:300]
        (err,) = resp.json()["detail"]
        assert err["loc"] == ["query", "seeds"] and "max_sweep_runs=5" in err["msg"]
        assert api.get("/runs").json()["total"] == 0  # nothing was queued


def test_a_run_id_beyond_64_bits_is_refused_naming_the_field(api: httpx.Client) -> None:
    for run_id in (2**63, -(2**63) - 1):
        resp = api.post("/worker/claim", json={"worker": "x:1", "run_id": run_id})
        assert resp.status_code == 422, resp.text
        assert resp.json()["detail"][0]["loc"] == ["body", "run_id"]
    resp = api.post("/worker/claim", json={"worker": "x:1", "run_id": 2**31 - 1})
    assert resp.status_code == 204  # a valid query: no such run
    # 64-bit but beyond PostgreSQL's 32-bit columns: never a 500 (SQLite: a valid query).
    resp = api.post("/worker/claim", json={"worker": "x:1", "run_id": 2**63 - 1})
    assert resp.status_code in (204, 422), resp.text
    assert api.get(f"/runs/{2**40}").status_code in (404, 422)


def test_a_body_with_a_utf8_byte_order_mark_is_refused(api: httpx.Client) -> None:
    body = b'\xef\xbb\xbf{"config": {"task": "reach_2d"}}'
    resp = api.post("/runs", content=body, headers={"Content-Type": "application/json"})
    assert resp.status_code == 422, resp.text
    (err,) = resp.json()["detail"]
    assert err["type"] == "json_invalid" and err["loc"] == ["body", 0]
    assert "byte order mark" in err["ctx"]["error"]


def test_csv_header_cells_and_indented_formulas_are_neutralised(api: httpx.Client) -> None:
    (run,) = create_runs(api, 1, tags=["csv"])
    rid = run["id"]
    claimed = api.post("/worker/claim", json={"worker": "csv:1", "run_id": rid})
    assert claimed.status_code == 200, claimed.text
    rows = [
        episode_row(0, **{'=HYPERLINK("http://x.example","y")': 1, "note": " =1+1"}),
        episode_row(1, **{"note": "\t -2", "plain": "a=b"}),
    ]
    resp = api.post(f"/worker/runs/{rid}/results", json={"worker": "csv:1", "episodes": rows})
    assert resp.status_code == 200, resp.text
    text = api.get(f"/runs/{rid}/metrics.csv").text
    header, first, second = list(csv.reader(io.StringIO(text)))
    assert '\'=HYPERLINK("http://x.example","y")' in header
    signs = ("=", "+", "-", "@")
    assert not [h for h in header if h.lstrip().startswith(signs)], header
    note = header.index("note")
    assert first[note] == "' =1+1" and second[note] == "'\t -2"
    assert second[header.index("plain")] == "a=b"


def test_a_released_run_is_queued_at_once_and_its_lease_stops_working(
    api: httpx.Client,
) -> None:
    (run,) = create_runs(api, 1, config={"seed": 7}, tags=["release"])
    rid = run["id"]
    first = api.post("/worker/claim", json={"worker": "rel:1", "run_id": rid}).json()
    lease = {"X-Ugarl-Lease": first["lease"]}
    resp = api.post(f"/worker/runs/{rid}/release", json={"worker": "rel:1"}, headers=lease)
    assert resp.status_code == 200, resp.text
    out = resp.json()
    assert (out["status"], out["worker"], out["attempts"]) == ("queued", None, 1)
    beat = api.post(f"/worker/runs/{rid}/heartbeat", json={"worker": "rel:1"}, headers=lease)
    assert beat.status_code == 409
    again = api.post(f"/worker/runs/{rid}/release", json={"worker": "rel:1"}, headers=lease)
    assert again.status_code == 409
    # Claimed again at once (no lease to wait for); a cancel meanwhile ends it cancelled.
    second = api.post("/worker/claim", json={"worker": "rel:2", "run_id": rid}).json()
    assert second["run"]["attempts"] == 2
    assert api.post(f"/runs/{rid}/cancel").status_code == 200
    lease = {"X-Ugarl-Lease": second["lease"]}
    resp = api.post(f"/worker/runs/{rid}/release", json={"worker": "rel:2"}, headers=lease)
    assert resp.status_code == 200 and resp.json()["status"] == "cancelled"


@pytest.mark.slow
def test_a_checkpoint_the_server_lost_ends_the_workers_run_without_lease_lost(
    start_server, tmp_path: Path
) -> None:
    server: LiveServer = start_server(env={"UGARL_LEASE_SECONDS": "2"})
    with server.client() as api:
        (run,) = create_runs(api, 1, config={**TINY, "seed": 3})
        rid = run["id"]
        assert api.post("/worker/claim", json={"worker": "gone:1"}).status_code == 200
        rows = {"worker": "gone:1", "episodes": [episode_row(e) for e in range(3)]}
        assert api.post(f"/worker/runs/{rid}/results", json=rows).status_code == 200
        put = api.put(
            f"/worker/runs/{rid}/checkpoint",
            params={"episode": 3, "worker": "gone:1"},
            content=b"checkpoint bytes",
        )
        assert put.status_code == 200, put.text
        # gone:1 stops heartbeating: its lease expires and the run is queued again.
        wait_until(lambda: api.get(f"/runs/{rid}").json()["status"] == "queued", 30)
        for path in server.data_dir.rglob("ckpt-*"):
            path.unlink()
        proc = subprocess.run(
            [*ugarl_command(), "worker", "--api", server.url, "--run", str(rid),
             "--heartbeat", "0.3", "--work-dir", str(tmp_path)],
            cwd=REPO, env=server.env, capture_output=True, text=True, timeout=180,
        )  # fmt: skip
        log = proc.stdout + proc.stderr
        final = api.get(f"/runs/{rid}").json()
    assert final["status"] == "failed" and "checkpoint at episode 3" in final["error"], final
    assert "lease lost" not in log, log
    assert "checkpoint" in log and "not resumed" in log, log


def test_a_number_beyond_a_32_bit_column_names_the_field(api: httpx.Client, store: str) -> None:
    """PostgreSQL keeps counters in 32-bit columns: a larger number is a 422 that names it
    (SQLite's integers are 64-bit: stored)."""
    (run,) = create_runs(api, 1, tags=["int32"])
    claimed = api.post("/worker/claim", json={"worker": "i32:1", "run_id": run["id"]})
    assert claimed.status_code == 200, claimed.text
    beat = {"worker": "i32:1", "env_steps": 2**40, "episodes": 1}
    resp = api.post(f"/worker/runs/{run['id']}/heartbeat", json=beat)
    if store == "sqlite":
        assert resp.status_code == 200, resp.text
        return
    assert resp.status_code == 422, resp.text
    (err,) = resp.json()["detail"]
    assert err["loc"] == ["env_steps"] and str(2**40) in err["msg"], err
