"""End-to-end support: a real uvicorn server on a real SQLite file, real worker processes.

Nothing is mocked: the server is ``uvicorn --factory backend.app:create_app`` in
a subprocess configured through its environment variables (``backend.settings``),
workers are ``python -m worker.runner`` subprocesses, and tests talk HTTP. The
server can be killed and restarted on the same port and database, and
:class:`TcpGate` sits between a client and the server to simulate a network
outage without restarting the server.
"""

from __future__ import annotations

import contextlib
import os
import re
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
TOKEN = "e2e-secret-token"

#: The tiny budget every e2e run uses (seconds per run on a busy 2-core machine).
TINY: dict[str, Any] = {
    "task": "reach_2d",
    "critic": "mc_dropout",
    "steps": 300,
    "hidden": 64,
    "batch_size": 64,
    "n_candidates": 64,
    "grid_size": 8,
    "eval_every": 2,
    "eval_episodes": 2,
    "checkpoint_every": 2,
}
#: reach_2d episodes are 50 steps long.
HORIZON = 50


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_until(
    pred: Callable[[], Any], timeout: float, interval: float = 0.1, what: str = ""
) -> Any:
    """Poll ``pred`` until it returns something truthy; fail the test after ``timeout``."""
    deadline = time.monotonic() + timeout
    last_exc: Exception | None = None
    while time.monotonic() < deadline:
        try:
            value = pred()
        except (httpx.TransportError, KeyError) as exc:
            last_exc, value = exc, None
        if value:
            return value
        time.sleep(interval)
    pytest.fail(
        f"timed out after {timeout:.0f} s waiting for {what or pred}"
        + (f" ({last_exc})" if last_exc else "")
    )


class LiveServer:
    """``uvicorn backend.app:create_app`` on a fixed port and database, restartable."""

    def __init__(
        self, tmp: Path, env: dict[str, str] | None = None, token: str | None = TOKEN
    ) -> None:
        self.tmp = tmp
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.token = token
        self.db = tmp / "experiments.db"
        self.env = {
            **os.environ,
            "DATABASE_URL": f"sqlite:///{self.db}",
            "UGARL_DATA_DIR": str(tmp / "data"),
            "UGARL_TOKEN": token or "",
            "UGARL_LEASE_SECONDS": "60",
            "UGARL_LEASE_CHECK_SECONDS": "0.5",
            "UGARL_EVENTS_POLL_SECONDS": "2",
            **(env or {}),
        }
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    def start(self, timeout: float = 30.0) -> LiveServer:
        assert self.proc is None, "already running"
        self.starts += 1
        log = (self.tmp / f"server-{self.starts}.log").open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "backend.app:create_app",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"],
            cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        log.close()

        def up() -> bool:
            assert self.proc is not None
            if self.proc.poll() is not None:
                pytest.fail(f"server exited with {self.proc.returncode}:\n{self.log()}")
            return httpx.get(f"{self.url}/api/schema", timeout=2).status_code == 200

        wait_until(up, timeout, what="the API server to come up")
        return self

    def kill(self) -> None:
        """SIGKILL: no graceful shutdown, exactly like a crash."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(10)
            self.proc = None

    def stop(self) -> None:
        if self.proc is not None:
            self.proc.terminate()
            try:
                self.proc.wait(10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(10)
            self.proc = None

    def log(self) -> str:
        return "\n".join(
            p.read_text(errors="replace") for p in sorted(self.tmp.glob("server-*.log"))
        )

    def client(self, **kw: Any) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.token}"} if self.token else {}
        return httpx.Client(base_url=self.url + "/api", headers=headers, timeout=30, **kw)


class WorkerProc:
    """One ``python -m worker.runner`` subprocess with its stderr in a file.

    ``api`` defaults to the server's URL; pass a :class:`TcpGate` URL to put a
    switchable network between them.
    """

    def __init__(
        self, server: LiveServer, log: Path, args: list[str], api: str | None = None
    ) -> None:
        self.log_path = log
        with log.open("wb") as f:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "worker.runner", "--api", api or server.url,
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


class TcpGate:
    """A TCP forwarder to the server that can refuse connections (``close``) and reopen.

    Closing it also cuts established connections, so a client sees connection
    resets and refusals, as when the API host goes away, while the server
    itself keeps its state.
    """

    def __init__(self, target_port: int) -> None:
        self.target = target_port
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self._listener: socket.socket | None = None
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()

    def open(self) -> None:
        s = socket.socket()
        s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        s.bind(("127.0.0.1", self.port))
        s.listen(64)
        self._listener = s
        threading.Thread(target=self._accept, args=(s,), daemon=True).start()

    def close(self) -> None:
        if self._listener is not None:
            with contextlib.suppress(OSError):
                self._listener.shutdown(socket.SHUT_RDWR)
            self._listener.close()
            self._listener = None
        with self._lock:
            for c in self._conns:
                with contextlib.suppress(OSError):
                    c.shutdown(socket.SHUT_RDWR)
                c.close()
            self._conns.clear()

    def _accept(self, listener: socket.socket) -> None:
        while True:
            try:
                client, _ = listener.accept()
            except OSError:
                return
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target))
            except OSError:
                client.close()
                continue
            with self._lock:
                self._conns += [client, upstream]
            for a, b in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pipe, args=(a, b), daemon=True).start()

    @staticmethod
    def _pipe(src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                dst.sendall(data)
        except OSError:
            pass
        finally:
            for s in (src, dst):
                with contextlib.suppress(OSError):
                    s.shutdown(socket.SHUT_RDWR)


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
    """The episode of the run's stored checkpoint (worker endpoint, needs the token)."""
    resp = api.get(f"/worker/runs/{run_id}/checkpoint")
    if resp.status_code == 404:
        return None
    resp.raise_for_status()
    return int(resp.headers["X-Checkpoint-Episode"])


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
