"""``ugarl serve``: the API + UI under uvicorn, plus N local worker subprocesses.

The flags are parsed by ``ugarl.serve``, which calls :func:`serve`.

Start-up: settings (flags > env > defaults) -> refuse an open non-loopback bind
-> migrate -> bind the socket -> spawn workers -> serve. The socket is bound
before the workers start so their first requests wait in the listen backlog
instead of racing the server's start.

Stop (Ctrl-C or SIGTERM): workers get SIGTERM first and up to
``executors.local.WORKER_GRACE_SECONDS`` to stop while the API still answers them, then the
server shuts down. A second Ctrl-C kills the workers and exits at once. Runs a
killed local worker leaves ``running`` are requeued at the next start
(``storage.leases.recover_interrupted``); remote workers' runs keep their worker.
"""

from __future__ import annotations

import importlib.util
import logging
import signal
import socket
import sys
import threading
from collections.abc import Callable
from types import FrameType

import uvicorn
from sqlalchemy.exc import OperationalError

from backend.db import Database
from backend.executors import Executor
from backend.executors.local import LocalExecutor
from backend.settings import Settings, SettingsError

log = logging.getLogger("ugarl.serve")

#: The GIL switch interval of the server process (seconds; Python's default is 0.005).
SWITCH_INTERVAL_S = 0.001


def _api_url(host: str, port: int) -> str:
    """The URL local workers use: a wildcard bind is reached over loopback."""
    if host in ("0.0.0.0", ""):
        host = "127.0.0.1"
    elif host == "::":
        host = "::1"
    if ":" in host:
        host = f"[{host}]"
    return f"http://{host}:{port}"


def bind(host: str, port: int) -> socket.socket:
    family = socket.AF_INET6 if ":" in host else socket.AF_INET
    # IPPROTO_TCP explicitly: asyncio sets TCP_NODELAY only on sockets whose proto says TCP;
    # with proto 0 every keep-alive response waits for a delayed ACK (Nagle).
    sock = socket.socket(family, socket.SOCK_STREAM, socket.IPPROTO_TCP)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(2048)
    sock.set_inheritable(False)
    return sock


class Server(uvicorn.Server):
    """uvicorn that stops the workers before it stops serving them."""

    def __init__(
        self, config: uvicorn.Config, pool: Executor | None, close_streams: Callable[[], None]
    ) -> None:
        super().__init__(config)
        self.pool = pool
        self.close_streams = close_streams
        self._stopping = False

    def handle_exit(self, sig: int, frame: FrameType | None) -> None:
        if self.pool is None or not self.pool.has_workers():
            # End SSE streams first, or they hold the graceful shutdown to its timeout.
            self.close_streams()
            super().handle_exit(sig, frame)
            return
        if self._stopping:  # second signal: no more waiting
            self.pool.kill()
            self.force_exit = True
            super().handle_exit(sig, frame)
            return
        self._stopping = True
        log.info("stopping workers (Ctrl-C again to force)")

        def stop_then_exit() -> None:
            assert self.pool is not None
            self.pool.stop(wait=True)
            self.close_streams()
            self.should_exit = True

        threading.Thread(target=stop_then_exit, name="ugarl-stop", daemon=True).start()


def serve(settings: Settings, access_log: bool = False) -> int:
    """Run until stopped; returns the exit code."""
    try:
        settings.check_bind()
    except SettingsError as exc:
        print(f"ugarl serve: {exc}", file=sys.stderr)
        return 2
    from backend.app import acquire_server_lock, create_app

    # Fail early (before binding) on a database in use, broken or too new.
    try:
        if (held := acquire_server_lock(settings)) is not None:
            held.release()  # the app takes it for real
    except RuntimeError as exc:
        print(f"ugarl serve: {exc}", file=sys.stderr)
        return 2
    except OperationalError as exc:
        print(f"ugarl serve: cannot open the database: {exc.orig}", file=sys.stderr)
        return 2
    db = Database.open(settings.database_url)
    try:
        db.migrate()
    finally:
        db.dispose()

    try:
        sock = bind(settings.host, settings.port)
    except OSError as exc:
        print(f"ugarl serve: cannot bind {settings.host}:{settings.port}: {exc}", file=sys.stderr)
        return 2
    port = sock.getsockname()[1]
    url = _api_url(settings.host, port)

    app = create_app(settings)
    # Heavy reads build pages in threads; a shorter GIL switch interval than the default
    # 5 ms lets the event loop (health, heartbeats, cached answers) in between (issue 21).
    sys.setswitchinterval(SWITCH_INTERVAL_S)
    pool: Executor | None = None
    n = settings.worker_count
    if settings.executor == "ray":
        try:
            from backend.executors.ray import RayExecutor
        except ImportError as exc:
            print(f"ugarl serve: --executor ray needs Ray ({exc}): pip install -e '.[ray]'",
                  file=sys.stderr)  # fmt: skip
            sock.close()
            return 2
        pool = RayExecutor(settings, url, settings.worker_credential)
    elif n > 0:
        if importlib.util.find_spec("worker") is None:
            log.warning("the worker package is not available; serving the API and UI only")
        else:
            pool = LocalExecutor(n, url, settings.worker_credential, app.state.instance)

    config = uvicorn.Config(
        app,
        log_level="info",
        access_log=access_log,
        timeout_graceful_shutdown=5,
    )
    app.state.executor = pool
    server = Server(config, pool, app.state.broadcaster.close_streams)
    where = "Ray tasks" if settings.executor == "ray" else f"{n if pool else 0} workers"
    print(f"ugarl: serving on {url} with {where}", file=sys.stderr, flush=True)
    # uvicorn re-raises the signal that stopped it once it is done; keep
    # handlers installed that ignore that echo so the exit is clean.
    previous = {s: signal.signal(s, lambda *_: None) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        if pool is not None:
            pool.start()
        server.run(sockets=[sock])
    finally:
        if pool is not None:
            pool.stop(wait=True)
        sock.close()
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0
