"""Continuing a succeeded run to a larger budget, end to end (real server, real worker).

The continued run resumes from the source's final checkpoint, so its rows and its
recording equal those of a run trained to the larger budget from the start, while the
source run is left as it was. A study whose budget is raised continues its shorter runs.
"""

from __future__ import annotations

import json
import subprocess
from pathlib import Path
from typing import Any

import pytest

from tests.support.recordings import column, read
from tests.support.server import ugarl_command

from .support import HORIZON, TINY, TOKEN, create_run, get_run, stored_rows, wait_status

pytestmark = pytest.mark.slow

FINISHED = {"succeeded", "failed", "cancelled"}
SHORT: dict[str, Any] = {**TINY, "steps": 300}
LONG: dict[str, Any] = {**TINY, "steps": 600}


def test_a_continued_run_equals_one_trained_to_the_larger_budget(
    live_server, api, spawn_worker, tmp_path
) -> None:
    spawn_worker()
    direct = create_run(api, LONG)
    source = create_run(api, SHORT)
    assert wait_status(api, direct, FINISHED, timeout=180)["status"] == "succeeded"
    assert wait_status(api, source, FINISHED, timeout=180)["status"] == "succeeded"
    before = stored_rows(api, source)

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
    assert stored_rows(api, cont["id"]) == stored_rows(api, direct)
    assert stored_rows(api, source) == before and get_run(api, source)["status"] == "succeeded"

    # The recording goes on from the source's: every episode once, in order.
    rec = api.get(f"/runs/{cont['id']}/recording.rrd")
    assert rec.status_code == 200, rec.text
    assert rec.headers["X-Recording-Episode"] == str(600 // HORIZON)
    path = tmp_path / "continued.rrd"
    path.write_bytes(rec.content)
    assert column(read(path, "/world/train/gripper"), "episode") == list(range(600 // HORIZON))


def test_continue_refuses_what_it_cannot_continue(live_server, api, spawn_worker) -> None:
    queued = create_run(api, SHORT)  # no worker yet: it stays queued
    assert get_run(api, queued)["can_continue"] is False  # what the UI's Continue… button reads
    resp = api.post(f"/runs/{queued}/continue", json={"steps": 600})
    assert resp.status_code == 409 and "only succeeded runs" in resp.json()["detail"]
    spawn_worker()
    assert wait_status(api, queued, FINISHED, timeout=180)["status"] == "succeeded"
    assert get_run(api, queued)["can_continue"] is True
    for steps, field in ((300, "steps"), (100, "steps"), (10**12, "steps")):
        bad = api.post(f"/runs/{queued}/continue", json={"steps": steps})
        assert bad.status_code == 422, bad.text
        assert bad.json()["detail"][0]["loc"] == ["body", field]
    unknown = api.post(f"/runs/{queued}/continue", json={"steps": 600, "seed": 3})
    assert unknown.status_code == 422 and unknown.json()["detail"][0]["loc"] == ["body", "seed"]
    missing = api.post("/runs/999999/continue", json={"steps": 600})
    assert missing.status_code == 404


STUDY = """
name = "budget"
title = "One line whose budget is raised"
seeds = [0, 1]

[[figures]]
id = "curve"
title = "Test success on 2-D Reach, MC Dropout"
kind = "curves"
task = "reach_2d"
steps = {steps}
metric = "test_success"
lines = [{{ critic = "mc_dropout" }}]
sweeps = [{{ base = {base} }}]
"""


@pytest.fixture
def server_env(tmp_path: Path) -> dict[str, str]:
    """The server reads study files from a folder of the test's (the launch endpoint)."""
    (tmp_path / "studies").mkdir()
    return {"UGARL_STUDIES_DIR": str(tmp_path / "studies")}


def _study(folder: Path, steps: int) -> str:
    base = {**TINY, "steps": steps}
    inline = "{ " + ", ".join(f"{k} = {json.dumps(v)}" for k, v in base.items()) + " }"
    path = folder / "studies" / "budget.toml"
    path.write_text(STUDY.format(steps=steps, base=inline))
    return str(path)


def _ugarl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ugarl_command(), *args], capture_output=True, text=True, timeout=120, check=False
    )


def test_raising_a_study_budget_continues_its_shorter_runs(
    live_server, api, spawn_worker, tmp_path
) -> None:
    """After the study's budget went from 300 to 600 steps, the 300-step runs are continued
    (seed 0 by `ugarl study run`, seed 1 by the page's launch endpoint), not started over."""
    spawn_worker()
    auth = ["--api", live_server.url, "--token", TOKEN]
    first = _ugarl("study", "run", _study(tmp_path, 300), *auth)
    assert first.returncode == 0 and "2 run(s) submitted" in first.stdout, first.stderr
    listed = api.get("/runs", params={"tag": "study:budget"}).json()["runs"]
    short = {r["config"]["seed"]: r["id"] for r in listed}
    for rid in short.values():
        assert wait_status(api, rid, FINISHED, timeout=180)["status"] == "succeeded"

    raised = _study(tmp_path, 600)
    dry = _ugarl("study", "run", raised, "--seeds", "0", "--dry-run", *auth)
    line = "reach_2d/mc_dropout/s0 (600 steps)"
    assert f"would continue #{short[0]} to {line}" in dry.stdout, dry.stdout + dry.stderr
    done = _ugarl("study", "run", raised, "--seeds", "0", *auth)
    assert done.returncode == 0, done.stderr
    assert f"(continues #{short[0]})" in done.stdout and "1 run(s) submitted" in done.stdout
    launched = api.post("/studies/budget/launch")
    assert launched.status_code == 201, launched.text
    (by_page,) = launched.json()["runs"]
    assert by_page["continued_from"] == short[1]
    assert by_page["tags"] == ["study:budget", "figure:curve"]
    assert by_page["name"] == "reach_2d/mc_dropout/steps=600/s1"
    longer = [r for r in api.get("/runs", params={"tag": "study:budget"}).json()["runs"]
              if r["config"]["steps"] == 600]  # fmt: skip
    assert sorted(r["continued_from"] for r in longer) == sorted(short.values())
    for r in longer:
        assert wait_status(api, r["id"], FINISHED, timeout=180)["status"] == "succeeded"
    again = _ugarl("study", "run", raised, *auth)
    assert "nothing submitted" in again.stdout
    status = _ugarl("study", "status", raised, *auth)
    assert "2/2 runs done" in status.stdout, status.stdout
