"""The local executor: N ``ugarl worker`` subprocesses of this machine, restarted if they crash."""

from __future__ import annotations

import contextlib
import ctypes
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from typing import Any

from backend import blas
from backend.settings import REPO_ROOT
from worker.contract.records import LOCAL_POOL_ENV

log = logging.getLogger("ugarl.serve")

#: How long workers get to stop (flush results, finish runs) after SIGTERM.
WORKER_GRACE_SECONDS = 20.0
#: A worker that dies within a minute of its start is restarted after these delays, in turn.
RESTART_BACKOFF_SECONDS = (1, 2, 5, 10, 30, 60)


def worker_command(api_url: str) -> list[str]:
    """``ugarl worker --api URL`` through the entry point's module (no install needed)."""
    return [sys.executable, "-m", "ugarl.main", "worker", "--api", api_url]


def _die_with_parent() -> None:
    """In the child (Linux): SIGTERM when the server process dies, so workers never orphan."""
    with contextlib.suppress(Exception):
        libc = ctypes.CDLL("libc.so.6", use_errno=True)
        libc.prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


class LocalExecutor:
    """N worker subprocesses supervised by one thread (see :class:`backend.executors.Executor`)."""

    def __init__(
        self, n: int, api_url: str, token: str | None, instance: str | None = None
    ) -> None:
        self.n = n
        self.api_url = api_url
        self.token = token  # the worker credential
        self.instance = instance  # the server's id: its restart takes these workers' runs back
        self.procs: list[subprocess.Popen[bytes] | None] = [None] * n
        self.started_at = [0.0] * n
        self.failures = [0] * n
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None

    def command(self) -> list[str]:
        # The token goes through UGARL_TOKEN (see _spawn), never argv: argv is visible in ps.
        return worker_command(self.api_url)

    def has_workers(self) -> bool:
        return any(self.procs)

    def health(self) -> dict[str, Any]:
        alive = sum(p is not None and p.poll() is None for p in self.procs)
        return {"kind": "local", "workers": self.n, "alive": alive}

    def _spawn(self, i: int) -> None:
        env = dict(os.environ)
        if blas.SET_HERE:  # the server's setting, not the user's: workers get the default
            env.pop(blas.VAR, None)
        env.pop("UGARL_WORKER_TOKEN", None)
        if self.token:
            env["UGARL_TOKEN"] = self.token
        if self.instance:
            env[LOCAL_POOL_ENV] = self.instance
        # Make `worker` importable even without an editable install.
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(REPO_ROOT), env.get("PYTHONPATH")) if p)
        self.procs[i] = proc = subprocess.Popen(
            self.command(),
            env=env,
            cwd=REPO_ROOT,
            # Own session: a terminal Ctrl-C reaches only the server, which
            # then stops the workers in order.
            start_new_session=True,
            preexec_fn=_die_with_parent if sys.platform == "linux" else None,
        )
        self.started_at[i] = time.monotonic()
        log.info("worker %d started (pid %d)", i, proc.pid)

    def start(self) -> None:
        """Spawn and supervise from one long-lived thread.

        PR_SET_PDEATHSIG fires when the *thread* that forked the child exits,
        so all spawns happen in this thread, which lives until the executor stops.
        """
        ready = threading.Event()

        def supervise() -> None:
            for i in range(self.n):
                self._spawn(i)
            ready.set()
            restart_at = [0.0] * self.n
            while not self.stopping.wait(1.0):
                for i, proc in enumerate(self.procs):
                    if proc is None or proc.poll() is None:
                        continue
                    now = time.monotonic()
                    if restart_at[i] == 0.0:
                        lived = now - self.started_at[i]
                        self.failures[i] = self.failures[i] + 1 if lived < 60 else 1
                        delay = RESTART_BACKOFF_SECONDS[
                            min(self.failures[i] - 1, len(RESTART_BACKOFF_SECONDS) - 1)
                        ]
                        log.warning(
                            "worker %d exited with %s; restarting in %ss", i, proc.returncode, delay
                        )
                        restart_at[i] = now + delay
                    elif now >= restart_at[i]:
                        restart_at[i] = 0.0
                        self._spawn(i)
            self._terminate()

        self._thread = threading.Thread(target=supervise, name="ugarl-workers", daemon=True)
        self._thread.start()
        ready.wait(30)

    def _terminate(self) -> None:
        alive = [p for p in self.procs if p is not None and p.poll() is None]
        for p in alive:
            with contextlib.suppress(ProcessLookupError):
                p.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + WORKER_GRACE_SECONDS
        for p in alive:
            try:
                p.wait(max(deadline - time.monotonic(), 0.1))
            except subprocess.TimeoutExpired:
                log.warning("worker pid %d did not stop in time; killing it", p.pid)
                p.kill()
                p.wait()

    def stop(self, wait: bool = True) -> None:
        self.stopping.set()
        if wait and self._thread is not None:
            self._thread.join(WORKER_GRACE_SECONDS + 10)

    def kill(self) -> None:
        self.stopping.set()
        for p in self.procs:
            if p is not None and p.poll() is None:
                with contextlib.suppress(ProcessLookupError):
                    p.kill()
