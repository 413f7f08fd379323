"""Read admission: the control plane is answered promptly behind any number of readers.

Why (issue 21): the event loop serves requests in arrival order, so ``/api/health`` or a
worker's heartbeat that arrives behind 1,000 simultaneous reads waited until the loop had
served all of them (1-2 ms of the loop each: middlewares, the cache, sending the answer).
Here at most ``slots`` reads are inside the app at once; the others wait at the door, where
each costs the loop only its parsing. A control-plane request (``/api/health``, the worker
protocol under ``/api/worker/``, the event stream) never waits at the door, so it is
answered after at most ``slots`` reads' worth of the loop's time.

A read that waits longer than ``wait_seconds``, or finds ``queue`` others already waiting,
gets a 503 with ``Retry-After``.
"""

from __future__ import annotations

import asyncio
import json
import math

from starlette.types import ASGIApp, Receive, Scope, Send

#: Paths that never wait: liveness, the workers' calls, the SSE stream (it stays open).
CONTROL_PREFIXES = ("/api/health", "/api/worker/", "/api/events")
READ_METHODS = frozenset({"GET", "HEAD"})


class ReadAdmission:
    """The outermost middleware: a bounded, FIFO door for GET and HEAD requests."""

    def __init__(self, app: ASGIApp, slots: int, queue: int, wait_seconds: float) -> None:
        self.app = app
        self.slots = slots
        self.queue = queue
        self.wait_seconds = wait_seconds
        self._sem = asyncio.Semaphore(slots)
        self.waiting = 0

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if (
            scope["type"] != "http"
            or scope["method"] not in READ_METHODS
            or scope["path"].startswith(CONTROL_PREFIXES)
        ):
            await self.app(scope, receive, send)
            return
        if self._sem.locked():
            if self.waiting >= self.queue:
                await self._busy(send, f"more than {self.queue} reads are waiting")
                return
            self.waiting += 1
            try:
                async with asyncio.timeout(self.wait_seconds):
                    await self._sem.acquire()
            except TimeoutError:
                await self._busy(send, f"a read waited {self.wait_seconds:g} s to be admitted")
                return
            finally:
                self.waiting -= 1
        else:
            await self._sem.acquire()
        try:
            await self.app(scope, receive, send)
        finally:
            self._sem.release()

    async def _busy(self, send: Send, why: str) -> None:
        body = json.dumps({"detail": f"the server is busy ({why}); retry shortly"}).encode()
        retry = str(max(1, math.ceil(self.wait_seconds / 5)))
        await send(
            {
                "type": "http.response.start",
                "status": 503,
                "headers": [
                    (b"content-type", b"application/json"),
                    (b"content-length", str(len(body)).encode()),
                    (b"retry-after", retry.encode()),
                ],
            }
        )
        await send({"type": "http.response.body", "body": body})
