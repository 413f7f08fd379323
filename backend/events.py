"""Live run changes for ``GET /api/events`` (server-sent events).

One background task polls ``runs.rev > last`` every ``events_poll_seconds``
and fans each changed run out to every subscriber, so N browser tabs cost one
indexed query per tick rather than N. Polling (instead of hooking each write
path) sees every change, whoever made it. Deletions have no row left to poll,
so the delete routes publish them directly.

The SSE ``id`` of a run event is its ``rev``; a reconnecting browser sends it
back as ``Last-Event-ID`` and first gets every run changed since.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
from dataclasses import dataclass, field

import anyio
from sqlalchemy import select

from backend.db import Database
from backend.models import ChangeCounter, Run
from backend.schemas.runs import run_out

log = logging.getLogger("ugarl.events")

#: Events a subscriber may fall behind before it is dropped (its browser reconnects).
QUEUE_SIZE = 2000
#: Most runs one poll reads; more are read on the next iteration right away.
POLL_BATCH = 500


@dataclass(frozen=True)
class Event:
    event: str
    data: str
    rev: int | None = None


#: Tells a stream to end (see Broadcaster.close_streams).
CLOSE = Event("close", "")


@dataclass(eq=False)
class Subscriber:
    queue: asyncio.Queue[Event] = field(default_factory=lambda: asyncio.Queue(QUEUE_SIZE))
    overflowed: bool = False


class Broadcaster:
    """Polls the runs table for changes and fans them out to SSE subscribers."""

    def __init__(self, db: Database, poll_seconds: float) -> None:
        self.db = db
        self.poll_seconds = poll_seconds
        self.subscribers: set[Subscriber] = set()
        self.last_rev = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self.closing = False

    # --- lifecycle (app lifespan) ------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self.last_rev = await anyio.to_thread.run_sync(self._current_rev)
        self._task = asyncio.create_task(self._run(), name="ugarl-events")

    async def stop(self) -> None:
        if self._task is not None:
            self._task.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._task
        self._task = None

    def _current_rev(self) -> int:
        with self.db.read() as s:
            return int(s.scalar(select(ChangeCounter.value).where(ChangeCounter.id == 1)) or 0)

    async def _run(self) -> None:
        while True:
            try:
                events = await anyio.to_thread.run_sync(self.changes_since, self.last_rev)
                for ev in events:
                    self._fan_out(ev)
                if events:
                    self.last_rev = max(self.last_rev, max(ev.rev or 0 for ev in events))
                if len(events) >= POLL_BATCH:
                    continue
            except Exception:  # keep streaming through a transient DB error
                log.exception("event poll failed")
            await asyncio.sleep(self.poll_seconds)

    # --- queries -----------------------------------------------------------------

    def changes_since(self, rev: int, limit: int = POLL_BATCH) -> list[Event]:
        """One ``run`` event per run changed after ``rev``, in rev order."""
        with self.db.read() as s:
            runs = s.scalars(select(Run).where(Run.rev > rev).order_by(Run.rev).limit(limit)).all()
            return [Event("run", json.dumps(run_out(r)), r.rev) for r in runs]

    # --- subscribers ---------------------------------------------------------------

    def subscribe(self) -> Subscriber:
        sub = Subscriber()
        self.subscribers.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self.subscribers.discard(sub)

    def _fan_out(self, ev: Event) -> None:
        for sub in list(self.subscribers):
            try:
                sub.queue.put_nowait(ev)
            except asyncio.QueueFull:
                sub.overflowed = True
                self.subscribers.discard(sub)

    def close_streams(self) -> None:
        """End every SSE stream (server shutdown); callable from any thread or a signal handler.

        Open event streams would otherwise hold the graceful shutdown until
        its timeout; browsers reconnect (with Last-Event-ID) to the next server.
        """
        self.closing = True
        if self._loop is None or self._loop.is_closed():
            return
        self._loop.call_soon_threadsafe(self._fan_out, CLOSE)

    def publish(self, event: str, payload: dict[str, object]) -> None:
        """Send an event from any thread (route handlers run in a thread pool)."""
        ev = Event(event, json.dumps(payload))
        if self._loop is None or self._loop.is_closed():
            return
        try:
            running = asyncio.get_running_loop()
        except RuntimeError:
            running = None
        if running is self._loop:
            self._fan_out(ev)
        else:
            self._loop.call_soon_threadsafe(self._fan_out, ev)
