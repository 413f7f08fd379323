"""4 writing clients and 20 polling readers at once for a bounded time: no 5xx, no
"database is locked", and every uploaded row arrives exactly once."""

from __future__ import annotations

import random
import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import pytest

from tests.support.records import TINY, episode_row, eval_row
from tests.support.server import LiveServer
from worker.contract.grids import encode_grid_values

DURATION = 30.0  # seconds of load, as the issue asks (4 writers, 20 readers)
WRITERS = 4
READERS = 20


@pytest.mark.slow
def test_writers_and_readers_together(tmp_path: Path) -> None:
    server = LiveServer(tmp_path / "load").start()
    grid = {
        "shape": [8, 8],
        "extent": [1.0, 1.5, 0.5, 1.0],
        "values_b64": encode_grid_values(np.ones((8, 8))),
    }
    problems: list[str] = []
    statuses: Counter[int] = Counter()
    uploaded: dict[int, int] = {}  # run -> episodes uploaded
    lock = threading.Lock()
    stop = threading.Event()

    def record(resp: httpx.Response, what: str) -> None:
        with lock:
            statuses[resp.status_code] += 1
            if resp.status_code >= 500 or "locked" in resp.text:
                problems.append(f"{what}: {resp.status_code} {resp.text[:200]}")

    def writer(i: int) -> None:
        name = f"writer-{i}"
        with server.client() as api:
            while not stop.is_set():
                resp = api.post("/runs", json={"config": TINY, "tags": ["load"]})
                record(resp, "create")
                resp = api.post("/worker/claim", json={"worker": name})
                record(resp, "claim")
                if resp.status_code != 200:
                    continue
                rid = resp.json()["run"]["id"]
                for batch in range(3):
                    eps = [episode_row(e) for e in range(10 * batch, 10 * batch + 10)]
                    body = {
                        "worker": name,
                        "episodes": eps,
                        "evaluations": [eval_row(batch, 10 * batch + 10, 500 * (batch + 1), 0.5)],
                        "grids": [{"episode": 10 * batch, **grid}],
                    }
                    record(api.post(f"/worker/runs/{rid}/results", json=body), "results")
                    # A retried (duplicate) upload, as after a lost response.
                    record(api.post(f"/worker/runs/{rid}/results", json=body), "results-retry")
                    hb = {
                        "worker": name,
                        "env_steps": 500 * (batch + 1),
                        "episodes": 10 * (batch + 1),
                    }
                    record(api.post(f"/worker/runs/{rid}/heartbeat", json=hb), "heartbeat")
                url = f"/worker/runs/{rid}/checkpoint"
                record(
                    api.put(url, params={"episode": 30, "worker": name}, content=b"c" * 50_000),
                    "ckpt",
                )
                fin = api.post(
                    f"/worker/runs/{rid}/finish", json={"worker": name, "status": "succeeded"}
                )
                record(fin, "finish")
                with lock:
                    uploaded[rid] = 30

    def reader(i: int) -> None:
        rng = random.Random(i)
        with server.client() as api:
            while not stop.is_set():
                known = list(uploaded) or [1]
                rid = rng.choice(known)
                path, params = rng.choice(
                    [
                        ("/runs", {"tag": "load", "limit": 50}),
                        (f"/runs/{rid}", {}),
                        (f"/runs/{rid}/metrics", {"since": 0}),
                        (f"/runs/{rid}/grids", {"full": 1}),
                        (
                            "/compare",
                            {"runs": ",".join(map(str, known[-20:])), "metric": "success"},
                        ),
                        ("/sweeps", {}),
                    ]
                )
                resp = api.get(path, params=params)
                if resp.status_code != 404:  # a run id guessed before it existed
                    record(resp, f"GET {path}")
                time.sleep(0.05)  # a polling UI, not a flood

    threads = [threading.Thread(target=writer, args=(i,)) for i in range(WRITERS)]
    threads += [threading.Thread(target=reader, args=(i,)) for i in range(READERS)]
    for t in threads:
        t.start()
    time.sleep(DURATION)
    stop.set()
    for t in threads:
        t.join(60)
    try:
        assert not problems, problems[:10]
        assert statuses[200] > 100, statuses
        assert len(uploaded) >= WRITERS, uploaded  # every writer completed runs
        with server.client() as api:
            for rid in uploaded:
                m = api.get(f"/runs/{rid}/metrics").json()
                assert [r["episode"] for r in m["episodes"]] == list(range(30))  # once each
                assert [r["epoch"] for r in m["evaluations"]] == [0, 1, 2]
                run = api.get(f"/runs/{rid}").json()
                assert run["status"] == "succeeded" and run["checkpoint_episode"] == 30
        log = server.log()
        assert "locked" not in log and "Traceback" not in log, log[-3000:]
    finally:
        server.stop()
