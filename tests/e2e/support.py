"""End-to-end helpers: real worker processes and run checks, on the harness of ``tests/support``.

Nothing is mocked: the server is a real ``ugarl serve`` (``tests.support.server``),
workers are ``ugarl worker`` subprocesses, and tests talk HTTP.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import subprocess
from pathlib import Path
from typing import Any

import httpx

from tests.support.records import HORIZON
from tests.support.records import TRAINABLE as TINY
from tests.support.server import REPO, LiveServer, TcpGate, ugarl_command, wait_until

# Importers of this module (the e2e tests) take the harness names from here too.
__all__ = ["HORIZON", "REPO", "TINY", "TOKEN", "LiveServer", "TcpGate", "WorkerProc", "wait_until"]

TOKEN = "e2e-secret-token"


class WorkerProc:
    """One ``ugarl worker`` subprocess with its stderr in a file.

    ``api`` defaults to the server's URL; pass a :class:`TcpGate` URL to put a
    switchable network between them.
    """

    def __init__(
        self, server: LiveServer, log: Path, args: list[str], api: str | None = None
    ) -> None:
        self.log_path = log
        with log.open("wb") as f:
            self.proc = subprocess.Popen(
                [*ugarl_command(), "worker", "--api", api or server.url,
                 "--token", server.token or "", *args],
                cwd=REPO, env=server.env, stdout=f, stderr=subprocess.STDOUT,
                # Own process group: teardown can reap the worker's children
                # (train()'s collector process) even after the worker was killed.
                start_new_session=True,
            )  # fmt: skip
        self.pid = self.proc.pid

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def kill_group(self) -> None:
        """SIGKILL the worker and whatever it forked (test teardown)."""
        with contextlib.suppress(ProcessLookupError, PermissionError):
            os.killpg(self.pid, signal.SIGKILL)
        with contextlib.suppress(subprocess.TimeoutExpired):
            self.proc.wait(10)

    def group_alive(self) -> list[int]:
        """Pids still alive in the worker's process group (the worker and its children)."""
        alive = []
        for stat in Path("/proc").glob("[0-9]*/stat"):
            try:
                fields = stat.read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[2]) == self.pid and fields[0] != "Z":  # pgrp, not a zombie
                alive.append(int(stat.parent.name))
        return alive

    def signal(self, sig: int) -> None:
        if self.proc.poll() is None:
            os.kill(self.pid, sig)

    def wait(self, timeout: float) -> int:
        return self.proc.wait(timeout)

    def alive(self) -> bool:
        return self.proc.poll() is None


# --------------------------------------------------------------------------- helpers


def create_run(api: httpx.Client, cfg: dict[str, Any]) -> int:
    resp = api.post("/runs", json={"config": cfg})
    assert resp.status_code == 201, resp.text
    return resp.json()["runs"][0]["id"]


def get_run(api: httpx.Client, run_id: int) -> dict[str, Any]:
    resp = api.get(f"/runs/{run_id}")
    resp.raise_for_status()
    return resp.json()


def wait_status(
    api: httpx.Client, run_id: int, statuses: set[str], timeout: float = 60.0
) -> dict[str, Any]:
    return wait_until(
        lambda: (r := get_run(api, run_id))["status"] in statuses and r,
        timeout,
        interval=0.2,
        what=f"run {run_id} to become {'/'.join(sorted(statuses))}",
    )


def metrics(api: httpx.Client, run_id: int) -> dict[str, list[dict[str, Any]]]:
    resp = api.get(f"/runs/{run_id}/metrics", params={"since": 0})
    resp.raise_for_status()
    return resp.json()


def checkpoint_episode(api: httpx.Client, run_id: int) -> int | None:
    """The episode of the run's stored checkpoint (None: none yet)."""
    return get_run(api, run_id)["checkpoint_episode"]


def stored_checkpoint(server: LiveServer, run_id: int) -> bytes:
    """The bytes of the run's one stored checkpoint file, read from the server's data folder
    (the download endpoint is for the lease holder only)."""
    (path,) = sorted(server.data_dir.glob(f"run-{run_id}/ckpt-*.bin"))
    return path.read_bytes()


def assert_complete(api: httpx.Client, run_id: int, cfg: dict[str, Any]) -> dict[str, Any]:
    """Episode rows 0..E-1 exactly once with increasing env steps; evaluations and grids present."""
    m = metrics(api, run_id)
    episodes = [r["episode"] for r in m["episodes"]]
    expected = cfg["steps"] // HORIZON
    assert sorted(episodes) == list(range(expected)), f"episode rows {episodes}"
    steps = [r["env_steps"] for r in sorted(m["episodes"], key=lambda r: r["episode"])]
    assert steps == [HORIZON * (i + 1) for i in range(expected)]
    epochs = [r["epoch"] for r in m["evaluations"]]
    assert sorted(epochs) == list(range(expected // cfg["eval_every"])), f"evaluation rows {epochs}"
    grids = api.get(f"/runs/{run_id}/grids").json()["grids"]
    assert sorted(g["episode"] for g in grids) == list(range(expected))  # planar: every episode
    assert all(g["shape"] == [cfg["grid_size"], cfg["grid_size"]] for g in grids)
    return m


def cancel_log_episodes(log: str, run_id: int) -> int:
    """Episodes the worker had seen when it learnt that ``run_id`` was cancelled."""
    m = re.search(rf"run {run_id}: cancellation received after (\d+) episodes", log)
    assert m, f"no cancellation acknowledgement in the worker log:\n{log}"
    return int(m.group(1))


def stored_rows(api: httpx.Client, run_id: int) -> dict[str, Any]:
    """Everything a run stored, without wall-clock times (to compare two runs row for row)."""
    m = metrics(api, run_id)
    grids = api.get(f"/runs/{run_id}/grids").json()["grids"]
    return {
        "episodes": [{k: v for k, v in r.items() if k != "wall_time"} for r in m["episodes"]],
        "evaluations": m["evaluations"],
        "grids": [api.get(f"/runs/{run_id}/grids/{g['episode']}").json()["values"] for g in grids],
    }
