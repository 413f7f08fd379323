"""Continuing a succeeded run to a larger budget, end to end (real server, real worker).

The continued run resumes from the source's final checkpoint, so its rows and its
recording equal those of a run trained to the larger budget from the start, while the
source run is left as it was.
"""

from __future__ import annotations

from typing import Any

import httpx
import pytest

from tests.support.recordings import column, read

from .support import HORIZON, TINY, create_run, get_run, metrics, wait_status

pytestmark = pytest.mark.slow

FINISHED = {"succeeded", "failed", "cancelled"}
SHORT: dict[str, Any] = {**TINY, "steps": 300}
LONG: dict[str, Any] = {**TINY, "steps": 600}


def rows(api: httpx.Client, run_id: int) -> dict[str, Any]:
    """Everything a run stored, without wall-clock times."""
    m = metrics(api, run_id)
    grids = api.get(f"/runs/{run_id}/grids").json()["grids"]
    return {
        "episodes": [{k: v for k, v in r.items() if k != "wall_time"} for r in m["episodes"]],
        "evaluations": m["evaluations"],
        "grids": [api.get(f"/runs/{run_id}/grids/{g['episode']}").json()["values"] for g in grids],
    }


def test_a_continued_run_equals_one_trained_to_the_larger_budget(
    live_server, api, spawn_worker, tmp_path
) -> None:
    spawn_worker()
    direct = create_run(api, LONG)
    source = create_run(api, SHORT)
    assert wait_status(api, direct, FINISHED, timeout=180)["status"] == "succeeded"
    assert wait_status(api, source, FINISHED, timeout=180)["status"] == "succeeded"
    before = rows(api, source)

    resp = api.post(f"/runs/{source}/continue", json={"steps": 600, "tags": ["longer"]})
    assert resp.status_code == 201, resp.text
    cont = resp.json()
    assert cont["status"] == "queued" and cont["continued_from"] == source
    assert cont["config"] == LONG | {k: v for k, v in cont["config"].items() if k not in LONG}
    assert cont["config"]["steps"] == 600 and cont["tags"] == ["longer"]
    assert cont["name"] == "reach_2d/mc_dropout/steps=600/s0"
    assert cont["env_steps"] == 300  # it starts where the source ended

    final = wait_status(api, cont["id"], FINISHED, timeout=180)
    assert final["status"] == "succeeded", final
    assert final["attempts"] == 1 and final["env_steps"] == 600
    assert rows(api, cont["id"]) == rows(api, direct)
    assert rows(api, source) == before and get_run(api, source)["status"] == "succeeded"

    # The recording goes on from the source's: every episode once, in order.
    rec = api.get(f"/runs/{cont['id']}/recording.rrd")
    assert rec.status_code == 200, rec.text
    assert rec.headers["X-Recording-Episode"] == str(600 // HORIZON)
    path = tmp_path / "continued.rrd"
    path.write_bytes(rec.content)
    assert column(read(path, "/world/train/gripper"), "episode") == list(range(600 // HORIZON))


def test_continue_refuses_what_it_cannot_continue(live_server, api, spawn_worker) -> None:
    queued = create_run(api, SHORT)  # no worker yet: it stays queued
    resp = api.post(f"/runs/{queued}/continue", json={"steps": 600})
    assert resp.status_code == 409 and "only succeeded runs" in resp.json()["detail"]
    spawn_worker()
    assert wait_status(api, queued, FINISHED, timeout=180)["status"] == "succeeded"
    for steps, field in ((300, "steps"), (100, "steps"), (10**12, "steps")):
        bad = api.post(f"/runs/{queued}/continue", json={"steps": steps})
        assert bad.status_code == 422, bad.text
        assert bad.json()["detail"][0]["loc"] == ["body", field]
    unknown = api.post(f"/runs/{queued}/continue", json={"steps": 600, "seed": 3})
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"] == ["body", "seed"]
    missing = api.post("/runs/999999/continue", json={"steps": 600})
    assert missing.status_code == 404
