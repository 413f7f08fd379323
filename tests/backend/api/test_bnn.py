"""``/api/bnn/moons`` on a real server: one job at a time, progress, result, caps."""

from __future__ import annotations

import time

import httpx
import pytest

from worker.contract.bnn import MAX_MOON_SAMPLES

pytestmark = pytest.mark.single_store  # no database involved

SMALL = {"models": ["gp", "kbnn"], "n_samples": 80, "grid": 10, "samples": 10}


@pytest.mark.slow
def test_a_job_runs_alone_reports_progress_and_returns_the_figure(api: httpx.Client) -> None:
    resp = api.post("/bnn/moons", json=SMALL)
    assert resp.status_code == 201, resp.text
    job = resp.json()
    assert job["status"] == "running" and [p["model"] for p in job["progress"]] == ["gp", "kbnn"]
    busy = api.post("/bnn/moons", json=SMALL)
    assert busy.status_code == 409 and "still running" in busy.json()["detail"]

    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        job = api.get("/bnn/moons").json()["job"]
        if job["status"] != "running":
            break
        time.sleep(0.3)
    assert job["status"] == "succeeded", job
    assert all(p["done"] and p["fraction"] == 1.0 for p in job["progress"])
    assert all(0.5 < p["accuracy"] <= 1.0 and p["seconds"] > 0 for p in job["progress"])

    result = api.get("/bnn/moons/result").json()["result"]
    assert result["config"]["n_samples"] == 80 and len(result["xs"]) == 10
    assert [p["model"] for p in result["panels"]] == ["gp", "kbnn"]
    assert len(result["panels"][1]["std"]) == 10 and len(result["train"]["x"]) == 56

    assert api.post("/bnn/moons/cancel").status_code == 409  # nothing runs now


def test_a_request_over_the_caps_is_refused_by_field(api: httpx.Client) -> None:
    resp = api.post("/bnn/moons", json={"n_samples": MAX_MOON_SAMPLES + 1})
    assert resp.status_code == 422
    assert "n_samples" in str(resp.json()["detail"])
    resp = api.post("/bnn/moons", json={"models": ["gp", "nope"]})
    assert resp.status_code == 422


@pytest.mark.slow
def test_a_running_job_can_be_cancelled(api: httpx.Client) -> None:
    resp = api.post("/bnn/moons", json={"models": ["kbnn"], "n_samples": 1000})
    assert resp.status_code == 201, resp.text
    cancelled = api.post("/bnn/moons/cancel")
    assert cancelled.status_code == 200 and cancelled.json()["job"]["status"] == "cancelled"
    assert api.post("/bnn/moons", json=SMALL).status_code == 201  # the slot is free again
    deadline = time.monotonic() + 120
    while api.get("/bnn/moons").json()["job"]["status"] == "running":
        assert time.monotonic() < deadline
        time.sleep(0.3)
