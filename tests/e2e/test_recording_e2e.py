"""Rerun recordings through the service: uploaded with checkpoints, served to the viewer."""

from __future__ import annotations

import os
import re
import signal
import subprocess

import httpx
import pytest

from tests.support.recordings import column, read

from .support import (
    HORIZON,
    TINY,
    assert_complete,
    checkpoint_episode,
    create_run,
    get_run,
    wait_status,
    wait_until,
)

pytestmark = pytest.mark.slow


def listening_addresses(port: int) -> set[str]:
    out = subprocess.run(["ss", "-Hltn"], capture_output=True, text=True, check=True).stdout
    return {
        parts[3].rsplit(":", 1)[0]
        for line in out.splitlines()
        if (parts := line.split()) and parts[3].rsplit(":", 1)[1] == str(port)
    }


@pytest.mark.parametrize("server_env", [{"UGARL_LEASE_SECONDS": "3"}])
def test_killed_worker_recording_covers_every_episode_once(
    live_server, api, spawn_worker, tmp_path
):
    cfg = {**TINY, "steps": 600}
    episodes = cfg["steps"] // HORIZON
    workers = {w.pid: w for w in (spawn_worker(), spawn_worker())}
    run_id = create_run(api, cfg)
    wait_until(lambda: checkpoint_episode(api, run_id), 60, 0.05, "a first checkpoint")
    holder = get_run(api, run_id)["worker"]
    victim = workers.pop(int(holder.rsplit(":", 1)[1]))
    victim.signal(signal.SIGKILL)
    victim.wait(10)
    assert get_run(api, run_id)["status"] == "running", "finished before the kill"
    final = wait_status(api, run_id, {"succeeded", "failed", "cancelled"}, timeout=120)
    assert final["status"] == "succeeded" and final["attempts"] == 2, final
    assert_complete(api, run_id, cfg)
    resp = api.get(f"/runs/{run_id}/recording.rrd")
    assert resp.status_code == 200, resp.text
    assert resp.headers["X-Recording-Episode"] == str(episodes)
    path = tmp_path / "run.rrd"
    path.write_bytes(resp.content)
    assert column(read(path, "/world/train/gripper"), "episode") == list(range(episodes))
    evals = column(read(path, "/world/eval/gripper", "eval_episode"), "eval_episode")
    assert evals == list(range(cfg["eval_episodes"] * episodes // cfg["eval_every"]))
    for pid in victim.group_alive():  # the killed worker's collector child, if it outlived it
        os.kill(pid, signal.SIGTERM)


def test_viewer_is_local_and_reads_only_its_own_origin(live_server, api, spawn_worker):
    spawn_worker()
    run_id = create_run(api, TINY)
    wait_status(api, run_id, {"succeeded"}, timeout=90)
    opened = api.post(f"/runs/{run_id}/viewer")
    assert opened.status_code == 200, opened.text
    body = opened.json()
    port = int(re.match(r"http://127\.0\.0\.1:(\d+)$", body["viewer"]).group(1))
    assert body["url"].startswith(body["viewer"] + "/?url=")
    assert "sig=" in body["recording"]  # the server has a token: the URL is signed
    assert body["command"] == f"rerun run-{run_id}.rrd"
    assert httpx.get(body["viewer"] + "/", timeout=10).status_code == 200
    assert listening_addresses(port) == {"127.0.0.1"}
    again = api.post(f"/runs/{run_id}/viewer").json()
    assert again["viewer"] == body["viewer"]  # one viewer per server

    ok = api.get(f"/runs/{run_id}/recording.rrd", headers={"Origin": body["viewer"]})
    assert ok.headers["Access-Control-Allow-Origin"] == body["viewer"]
    evil = api.get(f"/runs/{run_id}/recording.rrd", headers={"Origin": "http://evil.example"})
    assert "Access-Control-Allow-Origin" not in evil.headers

    live_server.stop()
    with pytest.raises(httpx.TransportError):
        httpx.get(body["viewer"] + "/", timeout=2)


def test_a_run_without_recording_says_so(live_server, api):
    run_id = create_run(api, {**TINY, "record": "off"})
    resp = api.get(f"/runs/{run_id}/recording.rrd")
    assert resp.status_code == 404
    assert "no recording" in resp.json()["detail"]
