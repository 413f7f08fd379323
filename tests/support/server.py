"""A real ``ugarl serve`` in a subprocess on 127.0.0.1, a temporary database and data folder.

The database is a SQLite file, or a PostgreSQL database when the ``store`` fixture
says so (:mod:`tests.support.stores`).

Nothing is mocked: the server is the ``ugarl`` entry point's ``serve`` command,
configured through its environment variables (``backend.settings``), with
``--workers N`` real training workers when asked. It listens on a free port
chosen once, so it can be killed and restarted on the same port and database.
:class:`TcpGate` sits between a client and the server to cut the network
without stopping the server.
"""

from __future__ import annotations

import contextlib
import os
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

from tests.support.leases import keep_leases
from tests.support.ports import free_port, listens
from tests.support.stores import new_database_url

REPO = Path(__file__).resolve().parents[2]
TOKEN = "test-secret-token"


def ugarl_command() -> list[str]:
    """``ugarl`` as ``python -m`` of the entry point's module: this checkout, no install needed."""
    return [sys.executable, "-m", "ugarl.main"]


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
    """One ``ugarl serve`` subprocess, restartable on the same port, database and data folder.

    ``token`` goes through ``UGARL_TOKEN`` (never argv); ``env`` adds or overrides
    server environment variables; ``args`` are further ``ugarl serve`` flags.
    ``db_path`` names a SQLite file, ``database_url`` any database; without either
    the server gets a new database of the current store.
    """

    def __init__(
        self,
        tmp: Path,
        *,
        token: str | None = None,
        workers: int = 0,
        env: dict[str, str] | None = None,
        db_path: Path | None = None,
        database_url: str | None = None,
        args: list[str] | None = None,
    ) -> None:
        self.tmp = tmp
        tmp.mkdir(parents=True, exist_ok=True)
        self.token = token
        self.workers = workers
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        if database_url is None:
            database_url = f"sqlite:///{db_path}" if db_path else new_database_url(tmp)
        self.database_url = database_url
        self.db_path = db_path or tmp / "experiments.db"
        self.data_dir = tmp / "data"
        self.env = {
            **os.environ,
            "PYTHONPATH": os.pathsep.join(
                p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p
            ),
            "DATABASE_URL": self.database_url,
            "UGARL_DATA_DIR": str(self.data_dir),
            "UGARL_TOKEN": token or "",
            "UGARL_LEASE_CHECK_SECONDS": "0.5",
            "UGARL_EVENTS_POLL_SECONDS": "0.2",
            **(env or {}),
        }
        self.args = args or []
        self.proc: subprocess.Popen[bytes] | None = None
        self.starts = 0

    @property
    def log_path(self) -> Path:
        return self.tmp / f"server-{self.starts}.log"

    def command(self) -> list[str]:
        return [
            *ugarl_command(), "serve", "--host", "127.0.0.1", "--port", str(self.port),
            "--workers", str(self.workers), *self.args,
        ]  # fmt: skip

    def start(self, timeout: float = 60.0) -> LiveServer:
        """Start and wait until ``/api/health`` answers from this server's own process; fail the
        test if it exits or hangs. At the first start a port that another process took
        meanwhile is given up for a new one (a restart keeps its port: it fails instead)."""
        assert self.proc is None, "already running"
        first = self.starts == 0
        for _attempt in range(3 if first else 1):
            self.starts += 1
            if self._start(timeout):
                return self
            self.port = free_port()  # taken between the draw and the bind: draw again
            self.url = f"http://127.0.0.1:{self.port}"
        pytest.fail(f"ugarl serve could not bind its port:\n{self.log()}")

    def _start(self, timeout: float) -> bool:
        """One start; False if the port was taken (the server could not bind it)."""
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                self.command(), cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT
            )
        taken = False

        def up() -> bool:
            nonlocal taken
            assert self.proc is not None
            if self.proc.poll() is not None:
                code, self.proc = self.proc.returncode, None
                text = self.log_path.read_text(errors="replace")
                if f"cannot bind 127.0.0.1:{self.port}" in text and "in use" in text:
                    taken = True
                    return True
                pytest.fail(f"ugarl serve exited with {code}:\n{self.log()}")
            # Another process on the port (its own test's server) may answer too: not up yet.
            answer = httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200
            return answer and listens(self.proc.pid, self.port)

        try:
            wait_until(up, timeout, what=f"ugarl serve on {self.url}")
        except BaseException:
            self.kill()
            raise
        return not taken

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 30.0) -> int | None:
        """Signal the server (SIGTERM: workers get their grace period) and wait; its exit code."""
        if self.proc is None:
            return None
        with contextlib.suppress(ProcessLookupError):
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(10)
        self.proc = None
        return code

    def kill(self) -> None:
        """SIGKILL: no graceful shutdown, exactly like a crash."""
        if self.proc is not None:
            self.proc.kill()
            self.proc.wait(10)
            self.proc = None

    def log(self) -> str:
        """Every start's output, oldest first."""
        return "\n".join(
            p.read_text(errors="replace") for p in sorted(self.tmp.glob("server-*.log"))
        )

    def client(self, auth: bool = True, leases: bool = True, **kw: Any) -> httpx.Client:
        """An HTTP client of ``/api`` (with the bearer token unless ``auth=False``) that
        keeps the lease of every run it claims (``tests.support.leases``) unless
        ``leases=False``."""
        headers = {"Authorization": f"Bearer {self.token}"} if auth and self.token else {}
        client = httpx.Client(base_url=self.url + "/api", headers=headers, timeout=30, **kw)
        return keep_leases(client) if leases else client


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
