"""Live run changes for ``GET /api/events`` (server-sent events).

One background task polls ``runs.rev > last`` every ``events_poll_seconds``
and fans each changed run out to every subscriber, so N browser tabs cost one
indexed query per tick rather than N. Polling (instead of hooking each write
path) sees every change, whoever made it. Deletions have no row left to poll,
so the delete routes publish them directly.

The SSE ``id`` of a run event is its ``rev``; a reconnecting browser sends it
back as ``Last-Event-ID`` and first gets every run changed since. That catch-up
comes from the same feed: the broadcaster keeps each run's latest event (up
to ``FEED_SIZE`` runs), so a reconnect storm costs no queries; only an id older
than what the feed has seen (the server's start, or evicted runs) is read from
the database.

On PostgreSQL a listener thread also ``LISTEN``s on the channel that every
change-counter update notifies (migration 0007): a notification ends the wait
between polls, so changes arrive in milliseconds; the poll stays the source of
truth (a dropped listener connection only costs latency).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import threading
from collections import OrderedDict
from dataclasses import dataclass, field

import anyio
from sqlalchemy import select
from sqlalchemy.engine import make_url

from backend.db import Database
from backend.models import ChangeCounter, Run
from backend.schemas.runs import run_out

log = logging.getLogger("ugarl.events")

#: Events a subscriber may fall behind before it is dropped (its browser reconnects).
QUEUE_SIZE = 2000
#: Most runs one poll reads; more are read on the next iteration right away.
POLL_BATCH = 500
#: PostgreSQL channel of the change counter's trigger (migrations/versions/0007).
CHANNEL = "ugarl_changes"
#: Runs whose latest event the feed keeps for catch-ups (~1.5 kB each).
FEED_SIZE = 10_000


@dataclass(frozen=True)
class Event:
    event: str
    data: str
    rev: int | None = None
    run_id: int | None = None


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
        #: run id -> its latest event, in rev order; complete for every rev > horizon.
        self.feed: OrderedDict[int, Event] = OrderedDict()
        self.horizon = 0
        self._loop: asyncio.AbstractEventLoop | None = None
        self._task: asyncio.Task[None] | None = None
        self._wake: asyncio.Event | None = None
        self._unlisten = threading.Event()
        self.closing = False

    # --- lifecycle (app lifespan) ------------------------------------------------

    async def start(self) -> None:
        self._loop = asyncio.get_running_loop()
        self._wake = asyncio.Event()
        self.last_rev = await anyio.to_thread.run_sync(self._current_rev)
        self.horizon = self.last_rev
        self._task = asyncio.create_task(self._run(), name="ugarl-events")
        if self.db.dialect == "postgresql":
            self._unlisten.clear()
            threading.Thread(target=self._listen, name="ugarl-listen", daemon=True).start()

    async def stop(self) -> None:
        self._unlisten.set()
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
                    self._remember(ev)
                    self._fan_out(ev)
                if events:
                    self.last_rev = max(self.last_rev, max(ev.rev or 0 for ev in events))
                if len(events) >= POLL_BATCH:
                    continue
            except Exception:  # keep streaming through a transient DB error
                log.exception("event poll failed")
            assert self._wake is not None
            with contextlib.suppress(TimeoutError):
                await asyncio.wait_for(self._wake.wait(), self.poll_seconds)
            self._wake.clear()  # before polling: a notification during the poll wakes the next wait

    def _listen(self) -> None:
        """PostgreSQL: wake the poll loop on every notification (reconnects after errors)."""
        import psycopg

        url = make_url(self.db.url).set(drivername="postgresql")
        conninfo = url.render_as_string(hide_password=False)
        while not self._unlisten.is_set():
            try:
                with psycopg.connect(conninfo, autocommit=True) as conn:
                    conn.execute(f"LISTEN {CHANNEL}")
                    self._wake_soon()  # changes made while not listening
                    while not self._unlisten.is_set():
                        for _ in conn.notifies(timeout=1.0, stop_after=1):
                            self._wake_soon()
            except psycopg.Error as exc:
                log.warning("LISTEN %s failed (%s); polling only, retrying in 5 s", CHANNEL, exc)
                self._unlisten.wait(5.0)

    def _wake_soon(self) -> None:
        if self._loop is not None and not self._loop.is_closed() and self._wake is not None:
            self._loop.call_soon_threadsafe(self._wake.set)

    # --- queries -----------------------------------------------------------------

    def changes_since(self, rev: int, limit: int = POLL_BATCH) -> list[Event]:
        """One ``run`` event per run changed after ``rev``, in rev order."""
        with self.db.read() as s:
            runs = s.scalars(select(Run).where(Run.rev > rev).order_by(Run.rev).limit(limit)).all()
            return [Event("run", json.dumps(run_out(r)), r.rev, r.id) for r in runs]

    # --- the shared feed -----------------------------------------------------------

    def _remember(self, ev: Event) -> None:
        if ev.run_id is None or ev.rev is None:
            return
        self.feed.pop(ev.run_id, None)
        self.feed[ev.run_id] = ev
        if len(self.feed) > FEED_SIZE:
            _, oldest = self.feed.popitem(last=False)
            self.horizon = max(self.horizon, oldest.rev or 0)

    def run_rev(self, run_id: int) -> int:
        """The change counter of run ``run_id``'s latest change seen; for a run the feed does
        not hold, the horizon (the feed holds every change after it, so the run's latest
        change is at or before it)."""
        ev = self.feed.get(run_id)
        return self.horizon if ev is None or ev.rev is None else ev.rev

    def catch_up(self, rev: int) -> list[Event] | None:
        """Every run's latest event after ``rev``, from the feed; None if it has not seen them."""
        if rev < self.horizon:
            return None
        out = []
        for ev in reversed(self.feed.values()):
            if (ev.rev or 0) <= rev:
                break
            out.append(ev)
        return out[::-1]

    # --- subscribers ---------------------------------------------------------------

    def subscribe(self) -> Subscriber:
        sub = Subscriber()
        self.subscribers.add(sub)
        return sub

    def unsubscribe(self, sub: Subscriber) -> None:
        self.subscribers.discard(sub)

    def _fan_out(self, ev: Event) -> None:
        if ev.event == "run_deleted" and ev.run_id is not None:
            self.feed.pop(ev.run_id, None)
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
        if event == "run_deleted" and isinstance(deleted := payload.get("id"), int):
            ev = Event(event, ev.data, None, deleted)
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
