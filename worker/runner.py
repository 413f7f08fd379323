"""``ugarl worker``: claim queued runs from the API, train them, stream the results back.

One worker process trains one run at a time in its main thread (so SIGTERM and
SIGINT reach it between episodes). Everything that talks to the network runs
in two daemon threads owned by :class:`HttpReporter`:

- a *sender* that uploads the records ``train()`` emits in batches (every
  ``batch_seconds`` or ``batch_records`` records) and the checkpoints in the
  same order, retrying with capped exponential backoff while the API is
  unreachable, so training never waits for the network;
- a *heartbeat* that renews the run's lease, reports progress and learns about
  cancellation (``cancelled``) or a lease taken over by another worker
  (``lost``); either makes :meth:`HttpReporter.should_stop` true, and the
  training loop polls that once per episode.

Guarantees, in order of importance:

1. A record handed to the reporter is either acknowledged by the API or the
   run is not finished by this worker (it stays ``running`` until its lease
   expires and is then requeued and resumed from the last checkpoint, which
   re-emits identical rows). ``finish`` is only posted after every record and
   checkpoint was acknowledged.
2. A checkpoint covering episodes ``< E`` is uploaded only after every record
   emitted before it, so the server never holds a checkpoint that is ahead of
   its rows (a resume from it re-emits nothing that was not already stored or
   still queued).
3. Reporting costs the training thread a dict copy and a deque append per
   record; JSON encoding and HTTP happen on the sender thread.

This module never imports ``backend``; it speaks the REST contract of
``docs/api.md`` only.
"""

from __future__ import annotations

import argparse
import collections
import logging
import os
import shutil
import signal
import socket
import sys
import tempfile
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx

from worker.contract.grids import encode_grid
from worker.contract.numbers import jsonable
from worker.contract.records import Record
from worker.core.version import code_version

log = logging.getLogger("ugarl.worker")

#: Default seconds between heartbeats; the server's lease is 60 s by default,
#: so a few missed heartbeats (a busy machine, a short API outage) are fine.
DEFAULT_HEARTBEAT = float(os.environ.get("UGARL_HEARTBEAT_SECONDS", "10"))
#: Default seconds between claims while the queue is empty.
DEFAULT_POLL = float(os.environ.get("UGARL_POLL_SECONDS", "2"))
#: Default longest wait before queued records are uploaded. Each upload costs
#: the API ~15 ms of CPU whatever its size (docs/benchmarks_reporting.md); at
#: 1 s a short run on a 2-core box with a co-located API measured ~+5% wall
#: time, at 3 s within the 3% target. Checkpoints and full batches
#: (batch_records) go at once regardless.
DEFAULT_BATCH_SECONDS = float(os.environ.get("UGARL_BATCH_SECONDS", "3"))

#: Limits of the finish call's text fields (docs/api.md, backend FinishIn), with margin.
MAX_ERROR_CHARS = 10_000
MAX_TRACEBACK_CHARS = 150_000

#: Status codes that mean "try again later" rather than "you are wrong".
_RETRY_STATUS = frozenset({401, 403, 408, 425, 429, 500, 502, 503, 504})
#: Status codes on a worker endpoint that mean the run is no longer ours
#: (another worker holds the lease, or the run was deleted).
_LOST_STATUS = frozenset({404, 409, 410})


def worker_id() -> str:
    """``host:pid``: unique per process and readable in the UI and the logs."""
    return f"{socket.gethostname()}:{os.getpid()}"


def _auth_headers(token: str | None) -> dict[str, str]:
    return {"Authorization": f"Bearer {token}"} if token else {}


def make_client(api: str, token: str | None, timeout: float = 30.0) -> httpx.Client:
    """An HTTP client for the API root ``api`` (``http://host:port``, with or without ``/api``)."""
    base = api.rstrip("/")
    if not base.endswith("/api"):
        base += "/api"
    return httpx.Client(
        base_url=base,
        headers=_auth_headers(token),
        timeout=httpx.Timeout(timeout, connect=5.0),
        # The API is local or on a LAN; proxies from the environment would
        # only get in the way (and cannot reach 127.0.0.1).
        trust_env=False,
        # Loading the CA bundle costs ~40 ms of CPU per client; a plain-http
        # API never does TLS (redirects are not followed), so skip it there.
        verify=not base.startswith("http://"),
    )


# --------------------------------------------------------------------------- reporter


class ApiRejected(RuntimeError):
    """The API refused an upload for a reason retrying cannot fix (e.g. 422)."""


class _Aborted(Exception):
    """Internal: the reporter was aborted while waiting for the API."""


@dataclass
class _Item:
    kind: str  # "episodes" | "evaluations" | "grids" | "checkpoint"
    payload: Any  # a record, or (spooled_path, episode) for checkpoints
    superseded: bool = False  # checkpoints: a newer one is queued behind it


@dataclass
class ReporterStats:
    """Counters for logs, tests and the overhead benchmark."""

    records: int = 0
    requests: int = 0
    failed_requests: int = 0
    checkpoints: int = 0
    bytes_checkpoints: int = 0
    heartbeats: int = 0
    outage_seconds: float = 0.0
    enqueue_seconds: float = 0.0  # time spent on the training thread inside the reporter
    sender_cpu_seconds: float = 0.0  # CPU time of the sender thread (set when it exits)
    heartbeat_cpu_seconds: float = 0.0  # CPU time of the heartbeat thread (set when it exits)
    #: (checkpoint episode, episodes acknowledged when it was uploaded) per upload:
    #: the second is never smaller than the first (rows before checkpoints).
    checkpoint_acks: list[tuple[int, int]] = field(default_factory=list)


class HttpReporter:
    """Streams a run's records, checkpoints and heartbeats to the API (see the module docstring).

    Construct it right after the claim; :meth:`start` launches the threads. The
    training thread only calls the :class:`worker.core.reporting.Reporter` methods;
    the runner then calls :meth:`finish` (flush and post the final status),
    :meth:`flush` alone (shutdown: leave the run for requeue) or :meth:`abort`
    (lease lost: drop everything), and finally :meth:`close`.
    """

    def __init__(
        self,
        api: str,
        run_id: int,
        worker: str | None = None,
        token: str | None = None,
        *,
        batch_seconds: float = DEFAULT_BATCH_SECONDS,
        batch_records: int = 50,
        max_request_records: int = 500,
        max_request_grids: int = 32,
        heartbeat_seconds: float = DEFAULT_HEARTBEAT,
        backoff_initial: float = 0.25,
        backoff_max: float = 10.0,
        spool_dir: Path | None = None,
        env_steps: int = 0,
        episodes: int = 0,
        timeout: float = 30.0,
        shutdown_flush_timeout: float = 30.0,
    ) -> None:
        self.api = api
        self.run_id = run_id
        self.worker = worker or worker_id()
        self.token = token
        self.batch_seconds = batch_seconds
        self.batch_records = batch_records
        self.max_request_records = max_request_records
        self.max_request_grids = max_request_grids
        self.heartbeat_seconds = heartbeat_seconds
        self.backoff_initial = backoff_initial
        self.backoff_max = backoff_max
        self.timeout = timeout
        self.shutdown_flush_timeout = shutdown_flush_timeout
        self._own_spool = spool_dir is None
        self.spool_dir = Path(spool_dir or tempfile.mkdtemp(prefix=f"ugarl-spool-{run_id}-"))
        self.spool_dir.mkdir(parents=True, exist_ok=True)

        # deque.append/popleft are atomic, so the training thread takes no lock.
        self._queue: collections.deque[_Item] = collections.deque()
        self._inflight = 0  # items taken off the queue but not acknowledged yet
        self._wake = threading.Event()  # sender: a batch is full / flush requested
        self._idle = threading.Condition()  # flush waits here for queue + inflight == 0
        self._closing = threading.Event()  # sender: exit once drained
        self._aborted = threading.Event()  # everything: stop now, drop what is queued
        self._stop = threading.Event()  # should_stop() for the training loop
        self._hb_stop = threading.Event()
        self._finishing = False  # finish posted: the heartbeat may now see "lost"

        self.cancelled = False
        self.lost = False
        self.stop_requested = False  # by a signal (runner) rather than the API
        #: Training episodes the reporter had seen when it learnt about the
        #: cancellation or lost lease (training stops within one more episode).
        self.stop_ack_episodes: int | None = None
        self.fatal: str | None = None  # set when the API rejected an upload for good
        self.episodes = episodes  # training progress as emitted (for heartbeats)
        self.env_steps = env_steps
        self.acked_episodes = 0  # 1 + highest episode index acknowledged by the API
        self.acked_checkpoint: int | None = None
        self.stats = ReporterStats()
        self._down_since: float | None = None
        self._threads: list[threading.Thread] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> HttpReporter:
        """Start the sender and heartbeat threads (idempotent)."""
        if self._threads:
            return self
        self._threads = [
            threading.Thread(target=self._sender, name=f"ugarl-sender-{self.run_id}", daemon=True),
            threading.Thread(
                target=self._heartbeat, name=f"ugarl-heartbeat-{self.run_id}", daemon=True
            ),
        ]
        for t in self._threads:
            t.start()
        return self

    def __enter__(self) -> HttpReporter:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ Reporter protocol

    def episode(self, row: Record) -> None:
        t0 = time.perf_counter()
        row = jsonable(row)
        self.episodes = int(row.get("episode", self.episodes - 1)) + 1
        if row.get("env_steps") is not None:
            self.env_steps = int(row["env_steps"])
        self._put(_Item("episodes", row))
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def evaluation(self, row: Record) -> None:
        t0 = time.perf_counter()
        self._put(_Item("evaluations", jsonable(row)))
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def grid(self, grid: Record) -> None:
        t0 = time.perf_counter()
        self._put(_Item("grids", encode_grid(grid)))
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def checkpoint(self, path: Path, episode: int) -> None:
        """Queue ``path`` for upload behind every record emitted so far.

        The training loop rewrites its checkpoint file before the sender may
        get to it (the API can be down for minutes), so the file is first
        pinned in the spool directory. ``worker.core.checkpoint.save_checkpoint``
        replaces the file atomically (temp file + rename), so a hard link keeps
        this version's bytes for free; a copy is the fallback across devices.
        """
        t0 = time.perf_counter()
        spooled = self.spool_dir / f"checkpoint-{episode:09d}.bin"
        spooled.unlink(missing_ok=True)
        try:
            os.link(path, spooled)
        except OSError:
            tmp = spooled.with_suffix(".tmp")
            shutil.copyfile(path, tmp)
            os.replace(tmp, spooled)
        # Older checkpoints still waiting (API down) are obsolete: this one goes
        # up after the same records and more. Drop their copies from the disk.
        with self._idle:  # rare (every checkpoint_every episodes), so a lock is fine
            for item in self._queue:
                if item.kind == "checkpoint" and not item.superseded:
                    item.superseded = True
                    item.payload[0].unlink(missing_ok=True)
        self._put(_Item("checkpoint", (spooled, int(episode))), wake=True)
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def should_stop(self) -> bool:
        """True once cancelled, lost, rejected or signalled (an Event read: train() polls often)."""
        return self._stop.is_set()

    @property
    def stopping(self) -> bool:
        """The same as :meth:`should_stop`, for the runner and tests."""
        return self._stop.is_set()

    # ------------------------------------------------------------------ runner API

    def request_stop(self) -> None:
        """Stop training at the next episode (SIGTERM/SIGINT); the run is left for requeue."""
        self.stop_requested = True
        self._stop.set()

    def pending(self) -> int:
        """Records and checkpoints not yet acknowledged by the API."""
        return len(self._queue) + self._inflight

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything queued so far is acknowledged; False on timeout, abort or lost."""
        deadline = None if timeout is None else time.monotonic() + timeout
        self._wake.set()
        with self._idle:
            while self.pending() and not self._aborted.is_set():
                if deadline is None and self.stop_requested:
                    # A signal arrived while we were waiting for the API: the
                    # worker must exit in bounded time.
                    deadline = time.monotonic() + self.shutdown_flush_timeout
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                self._wake.set()
                self._idle.wait(0.5 if remaining is None else min(0.5, remaining))
        return not self.pending() and not self._aborted.is_set()

    def finish(
        self,
        status: str,
        error: str | None = None,
        traceback_text: str | None = None,
        flush_timeout: float | None = None,
    ) -> bool:
        """Flush everything, then post the final ``status``; True once the API acknowledged it.

        Waits (with backoff) for the API to come back if it is down, unless the
        lease is lost or :meth:`abort` is called meanwhile.
        """
        if not self.flush(flush_timeout) and not self.fatal:
            return False
        self._finishing = True
        # The API caps error (20k) and traceback (200k) text; a 422 here would
        # leave the run unfinished, so keep the head of the message and the
        # tail of the traceback (where the failing frame is).
        if error is not None and len(error) > MAX_ERROR_CHARS:
            error = error[: MAX_ERROR_CHARS - 20] + " ... [truncated]"
        if traceback_text is not None and len(traceback_text) > MAX_TRACEBACK_CHARS:
            traceback_text = "[truncated] ...\n" + traceback_text[-(MAX_TRACEBACK_CHARS - 20) :]
        body = {
            "worker": self.worker,
            "status": status,
            "error": error,
            "traceback": traceback_text,
        }
        try:
            with make_client(self.api, self.token, self.timeout) as client:
                self._retry(
                    lambda: client.post(f"/worker/runs/{self.run_id}/finish", json=body), "finish"
                )
        except (_Aborted, ApiRejected) as exc:
            log.error("run %s: finish(%s) not recorded: %s", self.run_id, status, exc)
            return False
        log.info("run %s: finished as %s", self.run_id, status)
        return True

    def abort(self) -> None:
        """Stop both threads now and drop everything queued (the lease is gone or we must exit)."""
        self._aborted.set()
        self._stop.set()
        self._wake.set()
        self._hb_stop.set()
        with self._idle:
            self._idle.notify_all()

    def close(self, timeout: float = 10.0) -> None:
        """Stop the threads (after :meth:`finish`/:meth:`flush`, or dropping what is left)."""
        self._closing.set()
        self._hb_stop.set()
        if self.pending():
            # Whatever is still queued cannot be delivered by a reporter that
            # is going away; the run's lease expiry and resume re-create it.
            self._aborted.set()
        self._wake.set()
        for t in self._threads:
            t.join(timeout)
        if self._own_spool:
            shutil.rmtree(self.spool_dir, ignore_errors=True)

    # ------------------------------------------------------------------ internals

    def _put(self, item: _Item, wake: bool = False) -> None:
        if self._aborted.is_set() or self.fatal:
            return
        self._queue.append(item)
        self.stats.records += item.kind != "checkpoint"
        # Waking the sender per record would cost the training thread GIL
        # hand-offs; it wakes on its own every batch_seconds.
        if wake or len(self._queue) >= self.batch_records:
            self._wake.set()

    def _mark_lost(self, why: str) -> None:
        if self._finishing:
            return  # a finished run is not ours any more; that is expected
        if not self.lost:
            log.warning("run %s: lease lost (%s); stopping without finishing", self.run_id, why)
        self.lost = True
        if self.stop_ack_episodes is None:
            self.stop_ack_episodes = self.episodes
        self.abort()

    def _sleep(self, seconds: float) -> None:
        if self._aborted.wait(seconds):
            raise _Aborted

    def _retry(
        self,
        send: Callable[[], httpx.Response],
        what: str,
        accept: frozenset[int] = frozenset(),
    ) -> httpx.Response:
        """Call ``send`` until the API acknowledges it; backoff doubles up to ``backoff_max``.

        Raises :class:`_Aborted` when aborted (or the run is lost) and
        :class:`ApiRejected` for a client error retrying cannot fix; status
        codes in ``accept`` are returned like successes.
        """
        delay = self.backoff_initial
        attempt = 0
        while True:
            if self._aborted.is_set():
                raise _Aborted
            attempt += 1
            self.stats.requests += 1
            try:
                resp = send()
            except httpx.TransportError as exc:
                problem = f"{type(exc).__name__}: {exc}"
            else:
                if resp.status_code < 400 or resp.status_code in accept:
                    if self._down_since is not None:
                        down = time.monotonic() - self._down_since
                        self.stats.outage_seconds += down
                        log.info("run %s: API reachable again after %.1f s", self.run_id, down)
                        self._down_since = None
                    return resp
                if resp.status_code in _LOST_STATUS:
                    self._mark_lost(f"{what}: HTTP {resp.status_code} {resp.text[:200]}")
                    raise _Aborted
                if resp.status_code not in _RETRY_STATUS:
                    raise ApiRejected(f"{what}: HTTP {resp.status_code}: {resp.text[:2000]}")
                problem = f"HTTP {resp.status_code}: {resp.text[:200]}"
            self.stats.failed_requests += 1
            if self._down_since is None:
                self._down_since = time.monotonic()
                log.warning(
                    "run %s: %s failed (%s); retrying with backoff", self.run_id, what, problem
                )
            else:
                log.debug("run %s: %s attempt %d failed (%s)", self.run_id, what, attempt, problem)
            self._sleep(delay)
            delay = min(delay * 2, self.backoff_max)

    def _take_batch(self) -> tuple[dict[str, list[Record]], int]:
        """Pop records up to the next checkpoint (or the request cap); ordered, per kind."""
        batch: dict[str, list[Record]] = {"episodes": [], "evaluations": [], "grids": []}
        n = 0
        # Under the lock so flush() never sees an item neither queued nor in flight.
        with self._idle:
            while self._queue and n < self.max_request_records:
                item = self._queue[0]
                if item.kind == "checkpoint":
                    break
                if item.kind == "grids" and len(batch["grids"]) >= self.max_request_grids:
                    break
                self._queue.popleft()
                self._inflight += 1
                batch[item.kind].append(item.payload)
                n += 1
        return batch, n

    def _done(self, n: int) -> None:
        with self._idle:
            self._inflight -= n
            self._idle.notify_all()

    def _sender(self) -> None:
        try:
            self._sender_loop()
        finally:
            self.stats.sender_cpu_seconds = time.thread_time()

    def _sender_loop(self) -> None:
        with make_client(self.api, self.token, self.timeout) as client:
            try:
                while not self._aborted.is_set():
                    self._wake.wait(self.batch_seconds)
                    self._wake.clear()
                    self._drain(client)
                    if self._closing.is_set() and not self._queue:
                        break
            except _Aborted:
                pass
            except ApiRejected as exc:
                log.error("run %s: %s; stopping the run", self.run_id, exc)
                self._give_up(str(exc))
            except Exception as exc:  # a bug here must not hang the run silently
                log.exception("run %s: sender thread crashed", self.run_id)
                self._give_up(f"reporter sender crashed: {type(exc).__name__}: {exc}")
            finally:
                with self._idle:
                    self._idle.notify_all()

    def _give_up(self, why: str) -> None:
        """The API refuses our records for good: stop training; the runner posts ``failed``."""
        with self._idle:
            self.fatal = why
            self._queue.clear()
            self._inflight = 0
            self._stop.set()
            self._idle.notify_all()

    def _drain(self, client: httpx.Client) -> None:
        while self._queue and not self._aborted.is_set():
            batch, n = self._take_batch()
            if n:
                body = {"worker": self.worker, **batch}
                self._retry(
                    lambda body=body: client.post(f"/worker/runs/{self.run_id}/results", json=body),
                    f"upload of {n} records",
                )
                if batch["episodes"]:
                    self.acked_episodes = max(
                        self.acked_episodes,
                        1 + max(r.get("episode", -1) for r in batch["episodes"]),
                    )
                self._done(n)
            with self._idle:
                item = None
                if self._queue and self._queue[0].kind == "checkpoint":
                    item = self._queue.popleft()
                    self._inflight += 1
            if item is not None:
                # A superseded checkpoint is skipped: the newer one queued behind
                # it still goes after its rows, and an outage costs one upload.
                if not item.superseded:
                    self._upload_checkpoint(client, item)
                self._done(1)

    def _upload_checkpoint(self, client: httpx.Client, item: _Item) -> None:
        path, episode = item.payload

        def send() -> httpx.Response:
            # Re-read per attempt: the file stays on disk until acknowledged.
            return client.put(
                f"/worker/runs/{self.run_id}/checkpoint",
                params={"episode": episode, "worker": self.worker},
                content=path.read_bytes(),
                headers={"Content-Type": "application/octet-stream"},
            )

        try:
            size = path.stat().st_size
            self._retry(send, f"checkpoint upload (episode {episode})")
        except FileNotFoundError:
            return  # superseded (and deleted) by a newer checkpoint while we retried
        except ApiRejected as exc:
            # E.g. 413 above the server's max_checkpoint_bytes. The rows matter
            # more than resumability: keep training, say so loudly.
            log.error(
                "run %s: checkpoint at episode %d refused, run not resumable from it: %s",
                self.run_id,
                episode,
                exc,
            )
            path.unlink(missing_ok=True)
            return
        self.acked_checkpoint = episode
        self.stats.checkpoint_acks.append((episode, self.acked_episodes))
        self.stats.checkpoints += 1
        self.stats.bytes_checkpoints += size
        path.unlink(missing_ok=True)
        log.info(
            "run %s: checkpoint at episode %d uploaded (%.1f kB)", self.run_id, episode, size / 1e3
        )

    def heartbeat_once(self, client: httpx.Client) -> dict[str, Any] | None:
        """One heartbeat; updates ``cancelled``/``lost``; None if the API did not answer."""
        body = {"worker": self.worker, "env_steps": self.env_steps, "episodes": self.episodes}
        try:
            resp = client.post(f"/worker/runs/{self.run_id}/heartbeat", json=body)
        except httpx.TransportError as exc:
            log.debug("run %s: heartbeat failed: %s", self.run_id, exc)
            return None
        self.stats.heartbeats += 1
        if resp.status_code in _LOST_STATUS:
            self._mark_lost(f"heartbeat: HTTP {resp.status_code}")
            return None
        if resp.status_code >= 400:
            log.warning(
                "run %s: heartbeat: HTTP %s %s", self.run_id, resp.status_code, resp.text[:200]
            )
            return None
        data = resp.json()
        if data.get("lost"):
            self._mark_lost("heartbeat says lost")
        elif data.get("cancelled") and not self.cancelled:
            self.cancelled = True
            self.stop_ack_episodes = self.episodes
            self._stop.set()
            log.info(
                "run %s: cancellation received after %d episodes (%d env steps)",
                self.run_id,
                self.episodes,
                self.env_steps,
            )
        return data

    def _heartbeat(self) -> None:
        try:
            with make_client(self.api, self.token, min(self.timeout, 10.0)) as client:
                # A first beat right away: a run cancelled between claim and start
                # stops before its first episode.
                self._beat(client)
                while not self._hb_stop.wait(self.heartbeat_seconds):
                    self._beat(client)
        finally:
            self.stats.heartbeat_cpu_seconds = time.thread_time()

    def _beat(self, client: httpx.Client) -> None:
        try:
            self.heartbeat_once(client)
        except Exception:  # e.g. a proxy's HTML error page; the next beat may work
            log.exception("run %s: heartbeat failed unexpectedly", self.run_id)


# --------------------------------------------------------------------------- runner


def error_text(exc: BaseException) -> str:
    """``Type: message`` in one line for the run's ``error`` (the traceback has the rest).

    A multi-line message (e.g. a child process's traceback wrapped by the
    collector) is summarised by its last line, which names the original error.
    """
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[-1] if lines else ''}".rstrip(": ")


_AT_FORK_REGISTERED = False


def _default_signals() -> None:
    """In a forked child: SIGTERM and SIGINT back to their default actions."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@dataclass
class WorkerOptions:
    api: str
    token: str | None = None
    once: bool = False
    poll: float = DEFAULT_POLL
    heartbeat: float = DEFAULT_HEARTBEAT
    batch_seconds: float = DEFAULT_BATCH_SECONDS
    work_dir: Path | None = None
    keep_work: bool = False
    shutdown_flush_timeout: float = 30.0


class Worker:
    """The claim -> train -> finish loop (``ugarl worker``)."""

    def __init__(self, opts: WorkerOptions) -> None:
        self.opts = opts
        self.id = worker_id()
        self.shutdown = threading.Event()
        self._signals = 0
        self.reporter: HttpReporter | None = None
        self.runs_done = 0

    # -- signals ---------------------------------------------------------------

    def install_signal_handlers(self) -> None:
        global _AT_FORK_REGISTERED
        signal.signal(signal.SIGTERM, self._on_signal)
        signal.signal(signal.SIGINT, self._on_signal)
        if not _AT_FORK_REGISTERED:
            # train() forks its collector process; inheriting these handlers would
            # make the child swallow SIGTERM (it would only set flags in its copy
            # of this object), so an orphaned child could only be SIGKILLed.
            os.register_at_fork(after_in_child=_default_signals)
            _AT_FORK_REGISTERED = True

    def _on_signal(self, signum: int, frame: object) -> None:
        self._signals += 1
        name = signal.Signals(signum).name
        if self._signals == 1:
            log.info("%s: stopping after the current episode, flushing, then exiting", name)
            self.shutdown.set()
            if self.reporter is not None:
                self.reporter.request_stop()
        else:
            # A second signal: do not wait for an unreachable API any longer.
            log.warning("%s again: exiting without flushing", name)
            self.shutdown.set()
            if self.reporter is not None:
                self.reporter.abort()

    # -- loop ------------------------------------------------------------------

    def serve(self) -> int:
        version = code_version()
        # Load torch, MuJoCo and the training loop (seconds) before holding any
        # lease, so a claimed run starts training at once. A worker that cannot
        # import them must not claim: it would fail every queued run in turn.
        try:
            import worker.core.train  # noqa: F401
        except Exception:
            log.exception("cannot import the training code (worker.core.train); not claiming runs")
            return 1
        log.info("worker %s (code %s) polling %s", self.id, version, self.opts.api)
        delay = self.opts.poll
        with make_client(self.opts.api, self.opts.token) as client:
            while not self.shutdown.is_set():
                try:
                    resp = client.post(
                        "/worker/claim", json={"worker": self.id, "code_version": version}
                    )
                except httpx.TransportError as exc:
                    log.warning("claim failed (%s); retrying in %.1f s", exc, delay)
                    self.shutdown.wait(delay)
                    delay = min(delay * 2, max(30.0, self.opts.poll))
                    continue
                delay = self.opts.poll
                if resp.status_code == 204:
                    if self.opts.once:
                        log.info("nothing queued; exiting (--once)")
                        return 0
                    self.shutdown.wait(self.opts.poll)
                    continue
                if resp.status_code >= 400:
                    log.error("claim: HTTP %s %s", resp.status_code, resp.text[:500])
                    if resp.status_code in (401, 403):
                        return 2  # a wrong token will not fix itself
                    self.shutdown.wait(self.opts.poll)
                    continue
                claim = resp.json()
                self.run_claim(claim)
                self.runs_done += 1
                if self.opts.once:
                    break
        log.info("worker %s exiting", self.id)
        return 0

    def run_claim(self, claim: dict[str, Any]) -> str:
        """Train one claimed run end to end; returns what happened (for logs and tests)."""
        run = claim["run"]
        run_id = int(run["id"])
        work = Path(tempfile.mkdtemp(prefix=f"ugarl-run{run_id}-", dir=self.opts.work_dir))
        rep = HttpReporter(
            self.opts.api,
            run_id,
            self.id,
            self.opts.token,
            heartbeat_seconds=self.opts.heartbeat,
            batch_seconds=self.opts.batch_seconds,
            shutdown_flush_timeout=self.opts.shutdown_flush_timeout,
            spool_dir=work / "spool",
            env_steps=int(run.get("env_steps") or 0),
            episodes=int(run.get("episodes") or 0),
        )
        self.reporter = rep
        if self.shutdown.is_set():
            rep.request_stop()
        log.info(
            "run %s claimed (%s, attempt %s)%s",
            run_id,
            run.get("name"),
            run.get("attempts"),
            f", resuming from episode {claim['checkpoint']['episode']}"
            if claim.get("checkpoint")
            else "",
        )
        outcome = "?"
        try:
            rep.start()
            outcome = self._train_and_finish(claim, rep, work)
        finally:
            rep.close()
            self.reporter = None
            if not self.opts.keep_work:
                shutil.rmtree(work, ignore_errors=True)
        log.info("run %s: %s", run_id, outcome)
        return outcome

    def _train_and_finish(self, claim: dict[str, Any], rep: HttpReporter, work: Path) -> str:
        run = claim["run"]
        error: str | None = None
        tb: str | None = None
        result = None
        try:
            # Imported here, not at module level: `ugarl worker --help` and the
            # CLI of the server should not pay for torch (serve() preloads it).
            from worker.contract.config import TrainConfig
            from worker.core.train import train

            cfg = TrainConfig.model_validate(run["config"])
            resume = self._download_checkpoint(rep, work) if claim.get("checkpoint") else None
            if not rep.stopping:
                result = train(cfg, out=work / "out", reporter=rep, resume=resume)
        except _Aborted:
            pass
        except Exception as exc:
            error = error_text(exc)
            tb = traceback.format_exc()
            log.error("run %s failed: %s", rep.run_id, error)

        if rep.lost:
            rep.abort()
            return "lost (left to the worker that holds the lease)"
        if error is None and rep.fatal:
            error, tb = rep.fatal, None
        if error is not None:
            ok = rep.finish("failed", error, tb, flush_timeout=self._flush_timeout())
            return self._outcome(rep, "failed", ok)
        if rep.cancelled:
            ok = rep.finish("cancelled", flush_timeout=self._flush_timeout())
            return self._outcome(rep, "cancelled", ok)
        if rep.stop_requested or self.shutdown.is_set():
            # Leave the run `running`: its lease expires (or the server restarts)
            # and it is requeued and resumed from the checkpoint we flush now.
            flushed = rep.flush(self.opts.shutdown_flush_timeout)
            return f"interrupted, left for requeue ({'flushed' if flushed else 'NOT flushed'})"
        if result is not None and getattr(result, "stopped", False):
            return "stopped (left for requeue)"
        ok = rep.finish("succeeded", flush_timeout=self._flush_timeout())
        return self._outcome(rep, "succeeded", ok)

    @staticmethod
    def _outcome(rep: HttpReporter, status: str, recorded: bool) -> str:
        if recorded:
            return status
        if rep.lost:
            # E.g. the API restarted and requeued the run while we flushed.
            return f"{status} locally, but the lease was lost before finishing; the run is requeued"
        return f"{status} locally, NOT recorded (left for requeue)"

    def _flush_timeout(self) -> float | None:
        # Normally wait as long as it takes for the API; after a signal, bounded.
        return self.opts.shutdown_flush_timeout if self.shutdown.is_set() else None

    def _download_checkpoint(self, rep: HttpReporter, work: Path) -> Path | None:
        """Fetch the run's latest checkpoint into ``work``; None if the API has none."""
        dest = work / "resume.ckpt"
        with make_client(self.opts.api, self.opts.token, timeout=300.0) as client:
            resp = rep._retry(  # retry through API outages like any other call
                lambda: client.get(f"/worker/runs/{rep.run_id}/checkpoint"),
                "checkpoint download",
                accept=frozenset({404}),
            )
        if resp.status_code == 404:
            # Training is deterministic, so starting over re-creates identical rows.
            log.warning("run %s: the claim promised a checkpoint but there is none", rep.run_id)
            return None
        dest.write_bytes(resp.content)
        log.info(
            "run %s: resuming from checkpoint at episode %s (%.1f kB)",
            rep.run_id,
            resp.headers.get("X-Checkpoint-Episode"),
            len(resp.content) / 1e3,
        )
        return dest


# --------------------------------------------------------------------------- CLI


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--api",
        default=os.environ.get("UGARL_API", "http://127.0.0.1:8000"),
        help="API root, e.g. http://127.0.0.1:8000 (env UGARL_API)",
    )
    p.add_argument(
        "--token",
        default=os.environ.get("UGARL_TOKEN"),
        help="bearer token if the server requires one (env UGARL_TOKEN)",
    )
    p.add_argument(
        "--once",
        action="store_true",
        help="train at most one run, then exit (exit at once if none is queued)",
    )
    p.add_argument(
        "--poll",
        type=float,
        default=DEFAULT_POLL,
        metavar="SECONDS",
        help="seconds between claims while the queue is empty (default %(default)s)",
    )
    p.add_argument(
        "--heartbeat",
        type=float,
        default=DEFAULT_HEARTBEAT,
        metavar="SECONDS",
        help="seconds between heartbeats; cancellation is noticed within one "
        "heartbeat plus one episode (default %(default)s, env UGARL_HEARTBEAT_SECONDS)",
    )
    p.add_argument(
        "--batch-seconds",
        type=float,
        default=DEFAULT_BATCH_SECONDS,
        metavar="SECONDS",
        help="longest wait before records are uploaded (sooner after 50 records or a "
        "checkpoint); lower is livelier, higher costs the API less "
        "(default %(default)s, env UGARL_BATCH_SECONDS)",
    )
    p.add_argument(
        "--work-dir",
        type=Path,
        default=None,
        help="parent of the per-run temporary directories (default: system temp)",
    )
    p.add_argument(
        "--keep-work", action="store_true", help="keep per-run directories after finishing"
    )
    p.add_argument("-v", "--verbose", action="store_true", help="debug logging (every retry)")
    p.set_defaults(func=_run_from_args)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``ugarl worker`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "worker",
        help="claim queued runs from the API and train them",
        description="Claim queued runs from the ugarl API, train them and stream results back.",
    )
    _add_arguments(p)
    return p


def setup_logging(verbose: bool = False) -> None:
    """stderr logging tagged with the worker id, so interleaved worker logs stay readable."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(
        logging.Formatter(f"%(asctime)s worker {worker_id()} %(levelname)s %(message)s")
    )
    root = logging.getLogger("ugarl")
    root.handlers[:] = [handler]
    root.setLevel(logging.DEBUG if verbose else logging.INFO)
    root.propagate = False


def _run_from_args(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    worker = Worker(
        WorkerOptions(
            api=args.api,
            token=args.token,
            once=args.once,
            poll=args.poll,
            heartbeat=args.heartbeat,
            batch_seconds=args.batch_seconds,
            work_dir=args.work_dir,
            keep_work=args.keep_work,
        )
    )
    worker.install_signal_handlers()
    return worker.serve()


def main(argv: list[str] | None = None) -> int:
    """``python -m worker.runner --api URL [--token T] [--once] [--poll S]``."""
    parser = argparse.ArgumentParser(prog="ugarl worker", description=__doc__.split("\n")[0])
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
