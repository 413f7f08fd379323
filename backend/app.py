"""``create_app(settings) -> FastAPI``: the API, the SSE stream and the static UI.

Request pipeline (outermost first, ``backend.security``): Host -> Origin ->
bearer token -> body content type, size and encoding -> cached light reads
(``api.reads``) -> FastAPI routing. Auth
comes before the body so an unauthorised client learns nothing (not even
whether its body was too large) and nothing is read or changed.
"""

from __future__ import annotations

import asyncio
import contextlib
import fcntl
import logging
import os
import re
import secrets
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

import anyio
from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from sqlalchemy.exc import DataError, OperationalError
from sqlalchemy.exc import TimeoutError as PoolTimeout
from starlette.exceptions import HTTPException as StarletteHTTPException

import backend.blas  # noqa: F401 - must run before numpy is imported
from backend.api.admission import ReadAdmission
from backend.api.heavy import HeavyReads
from backend.api.main import api_router
from backend.api.openapi import OpenAPI31App
from backend.api.reads import CachedReads, LightReads
from backend.db import Database, PostgresServerLock
from backend.errors import ServiceError
from backend.events import Broadcaster
from backend.security import BodyGuard, HostGuard, OriginGuard, TokenAuth, json_invalid
from backend.settings import Settings
from backend.storage import leases
from backend.ui import missing_ui_message, mount_ui
from backend.validation import clean_errors
from backend.viewer import RerunViewer
from worker.contract.version import code_version

log = logging.getLogger("ugarl.backend")


#: What a PostgreSQL ``integer`` column holds.
INT32 = (-(2**31), 2**31 - 1)


def out_of_range(params: object) -> list[tuple[str, int]]:
    """The bound parameters of a failed statement that a 32-bit column cannot hold, by name
    (SQLAlchemy's ``run_id_1`` -> ``run_id``), so the 422 names the field."""
    rows = params if isinstance(params, list | tuple) else [params]
    found: dict[str, int] = {}
    for row in rows:
        if not isinstance(row, dict):
            continue
        for key, value in row.items():
            number = isinstance(value, int) and not isinstance(value, bool)
            if number and not INT32[0] <= value <= INT32[1]:
                found.setdefault(re.sub(r"_\d+$", "", str(key)), value)
    return list(found.items())


class ServerLock:
    """An exclusive ``flock`` on ``<database>-server.lock`` for the server's lifetime.

    One server per database: a second one would requeue the first one's
    running runs at its start. The kernel drops the lock when the process
    dies, so a crash never leaves a stale lock.
    """

    def __init__(self, fd: int, path: Path) -> None:
        self.fd = fd
        self.path = path

    @classmethod
    def acquire(cls, db_path: Path) -> ServerLock:
        path = db_path.with_name(db_path.name + "-server.lock")
        path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RuntimeError(
                f"another ugarl server is already using {db_path} (lock {path}); "
                "stop it or set DATABASE_URL to another file"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        return cls(fd, path)

    def release(self) -> None:
        with contextlib.suppress(OSError):
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)


def acquire_server_lock(settings: Settings) -> ServerLock | PostgresServerLock | None:
    """One server per database: the lock file next to SQLite, an advisory lock on PostgreSQL."""
    if settings.sqlite_path is not None:
        return ServerLock.acquire(settings.sqlite_path)
    if settings.database_url.startswith("postgresql"):
        return PostgresServerLock.acquire(settings.database_url)
    return None


def create_app(settings: Settings | None = None) -> FastAPI:
    """Build the application; the schema is migrated and interrupted runs requeued at startup."""
    settings = settings or Settings.load()
    db = Database.open(settings.database_url)
    broadcaster = Broadcaster(db, settings.events_poll_seconds)
    viewer = RerunViewer(settings.viewer_host)  # started on first use (POST /api/runs/{id}/viewer)

    async def lease_loop() -> None:
        # Claims check leases too; this catches expiries while nobody claims.
        while True:
            await asyncio.sleep(settings.lease_check_seconds)
            try:
                await anyio.to_thread.run_sync(_expire_leases)
            except Exception:
                log.exception("lease check failed")

    def _expire_leases() -> None:
        with db.write() as s:
            leases.expire_leases(s, settings)
            s.commit()

    lock: list[ServerLock | PostgresServerLock] = []

    def _startup() -> None:
        # Before requeueing "interrupted" runs: they may be another server's live runs.
        if (held := acquire_server_lock(settings)) is not None:
            lock.append(held)
        db.migrate()
        settings.data_dir.mkdir(parents=True, exist_ok=True)
        if not (settings.frontend_dir / "index.html").is_file():
            log.error("%s", missing_ui_message(settings.frontend_dir).splitlines()[0])
        with db.write() as s:
            n = leases.recover_interrupted(s, settings)
        if n:
            log.warning("requeued %d runs whose local workers stopped with the server", n)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await anyio.to_thread.run_sync(_startup)
        await broadcaster.start()
        lease_task = asyncio.create_task(lease_loop(), name="ugarl-leases")
        try:
            yield
        finally:
            lease_task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await lease_task
            await broadcaster.stop()
            await anyio.to_thread.run_sync(viewer.stop)
            db.dispose()
            for held in lock:
                held.release()

    version = code_version()
    app = OpenAPI31App(
        title="ugarl",
        summary="Uncertainty-guided active RL: experiment API",
        version=version,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.db = db
    app.state.broadcaster = broadcaster
    app.state.viewer = viewer
    app.state.heavy_reads = HeavyReads(
        settings.heavy_reads, settings.heavy_read_wait_seconds, settings.stall_seconds
    )
    app.state.light_reads = LightReads(
        db,
        broadcaster,
        threads=settings.light_reads,
        queue=settings.light_read_queue,
        wait_seconds=settings.light_read_wait_seconds,
        cache_bytes=settings.read_cache_bytes,
    )
    app.state.code_version = version
    # Names this server process; its local workers send it with their claims.
    app.state.instance = secrets.token_hex(16)

    @app.exception_handler(ServiceError)
    async def _service_error(request: Request, exc: ServiceError) -> JSONResponse:
        headers = getattr(exc, "headers", None)
        return JSONResponse({"detail": exc.detail}, status_code=exc.status, headers=headers)

    @app.exception_handler(RequestValidationError)
    async def _validation_error(request: Request, exc: RequestValidationError) -> JSONResponse:
        return JSONResponse({"detail": clean_errors(exc.errors())}, status_code=422)

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
        # FastAPI turns a body json.loads cannot parse for other reasons than syntax
        # (nesting deeper than the recursion limit) into a bare 400.
        if exc.status_code == 400 and isinstance(exc.__cause__, RecursionError | ValueError):
            return JSONResponse({"detail": json_invalid(None, f"{exc.__cause__}")}, status_code=422)
        return JSONResponse(
            {"detail": exc.detail}, status_code=exc.status_code, headers=exc.headers
        )

    @app.exception_handler(OperationalError)
    @app.exception_handler(PoolTimeout)
    async def _db_busy(request: Request, exc: OperationalError | PoolTimeout) -> JSONResponse:
        # busy_timeout and the pool's size make these rare; a 503 tells clients to retry.
        log.error("database error: %s", exc)
        return JSONResponse(
            {"detail": "database temporarily unavailable; retry"},
            status_code=503,
            headers={"Retry-After": "1"},
        )

    @app.exception_handler(DataError)
    async def _out_of_range(request: Request, exc: DataError) -> JSONResponse:
        # PostgreSQL's integer columns are 32-bit: a larger (but 64-bit) number in a path,
        # query or body is the client's error, not the server's.
        if "out of range" not in str(exc.orig):
            raise exc
        named = out_of_range(exc.params)
        detail = [
            {
                "loc": [name],
                "msg": f"{name}={value} is out of range: this database keeps it in a 32-bit "
                f"integer column ({INT32[0]}..{INT32[1]})",
                "type": "value_error",
            }
            for name, value in named
        ] or [{"loc": [], "msg": f"a number is out of range: {exc.orig}", "type": "value_error"}]
        return JSONResponse({"detail": detail}, status_code=422)

    app.include_router(api_router, prefix="/api")
    mount_ui(app, settings.frontend_dir)
    # add_middleware wraps: the last added runs first.
    app.add_middleware(CachedReads, reads=app.state.light_reads)
    app.add_middleware(
        BodyGuard,
        json_bytes=settings.max_json_bytes,
        checkpoint_bytes=settings.max_checkpoint_bytes,
    )
    app.add_middleware(TokenAuth, token=settings.token, worker_token=settings.worker_token)
    app.add_middleware(OriginGuard)
    app.add_middleware(HostGuard, names=settings.host_names)
    app.add_middleware(
        ReadAdmission,
        slots=settings.admitted_reads,
        queue=settings.admission_queue,
        wait_seconds=settings.admission_wait_seconds,
    )
    return app
