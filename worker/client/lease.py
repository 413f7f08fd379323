"""Keeping a claimed run's lease: the heartbeat thread.

The server's lease on a run expires unless the worker renews it; each
heartbeat also reports progress and brings back what the server wants:
``cancelled`` (the user asked to stop) or ``lost`` (the lease went to another
worker). A heartbeat that fails is simply tried again next period: the lease
outlives several missed beats.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable
from typing import Any, Protocol

import httpx

from worker.client.http import LOST_STATUS, Connection
from worker.contract.protocol import HEARTBEAT_PATH, HeartbeatIn, HeartbeatOut, run_path

log = logging.getLogger("ugarl.worker")

#: Default seconds between heartbeats; the server's lease is 60 s by default,
#: so a few missed heartbeats (a busy machine, a short API outage) are fine.
DEFAULT_HEARTBEAT = float(os.environ.get("UGARL_HEARTBEAT_SECONDS", "10"))


class HeartbeatStats(Protocol):
    heartbeats: int
    heartbeat_cpu_seconds: float


class LeaseKeeper:
    """Renews the lease of run ``run_id`` every ``seconds`` on its own daemon thread.

    ``conn`` carries the run's lease. ``progress()`` gives ``(env_steps, episodes)`` for
    each beat; ``on_cancelled()`` is called once when the server asks to stop,
    ``on_lost(why)`` when the run is not ours any more. A beat is not retried: the next
    one comes a period later, and the lease outlives several missed beats.
    """

    def __init__(
        self,
        conn: Connection,
        run_id: int,
        worker: str,
        *,
        seconds: float,
        progress: Callable[[], tuple[int, int]],
        on_cancelled: Callable[[], None],
        on_lost: Callable[[str], None],
        stats: HeartbeatStats,
    ) -> None:
        self.conn = conn
        self.run_id = run_id
        self.worker = worker
        self.seconds = seconds
        self.progress = progress
        self.on_cancelled = on_cancelled
        self.on_lost = on_lost
        self.stats = stats
        self.cancelled = False
        self.stopped = threading.Event()
        self.thread = threading.Thread(
            target=self._run, name=f"ugarl-heartbeat-{run_id}", daemon=True
        )

    def beat_once(self, client: httpx.Client) -> dict[str, Any] | None:
        """One heartbeat; None if the API did not answer usefully."""
        env_steps, episodes = self.progress()
        body = HeartbeatIn(worker=self.worker, env_steps=env_steps, episodes=episodes)
        try:
            resp = client.post(run_path(HEARTBEAT_PATH, self.run_id), json=body.model_dump())
        except httpx.TransportError as exc:
            log.debug("run %s: heartbeat failed: %s", self.run_id, exc)
            return None
        self.stats.heartbeats += 1
        if resp.status_code in LOST_STATUS:
            self.on_lost(f"heartbeat: HTTP {resp.status_code}")
            return None
        if resp.status_code >= 400:
            log.warning(
                "run %s: heartbeat: HTTP %s %s", self.run_id, resp.status_code, resp.text[:200]
            )
            return None
        data = resp.json()
        beat = HeartbeatOut.model_validate(data)
        if beat.lost:
            self.on_lost("heartbeat says lost")
        elif beat.cancelled and not self.cancelled:
            self.cancelled = True
            self.on_cancelled()
        return data

    def start(self) -> None:
        self.thread.start()

    def stop(self) -> None:
        self.stopped.set()

    def join(self, timeout: float | None = None) -> None:
        if self.thread.ident is not None:
            self.thread.join(timeout)

    def _run(self) -> None:
        try:
            with self.conn.client(min(self.conn.timeout, 10.0)) as client:
                # A first beat right away: a run cancelled between claim and start
                # stops before its first episode.
                self._beat(client)
                while not self.stopped.wait(self.seconds):
                    self._beat(client)
        finally:
            self.stats.heartbeat_cpu_seconds = time.thread_time()

    def _beat(self, client: httpx.Client) -> None:
        try:
            self.beat_once(client)
        except Exception:  # e.g. a proxy's HTML error page; the next beat may work
            log.exception("run %s: heartbeat failed unexpectedly", self.run_id)
