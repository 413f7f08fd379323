"""The HTTP reporter: a run's records and checkpoints streamed to the API.

:class:`HttpReporter` is the :class:`worker.core.reporting.Reporter` of a run
claimed from the API. It puts three parts together, each with one job: the
:class:`worker.client.spool.Outbox` (the training thread only appends to it;
files are pinned in its spool), a *sender* thread that uploads the outbox in
batches (every ``batch_seconds`` or ``batch_records`` records) and the files in
the same order through the :data:`worker.client.http.HELD_RUN` retry profile,
so training never waits for the network, and a
:class:`worker.client.lease.LeaseKeeper` that renews the lease and learns about
cancellation or a lost lease; either makes :meth:`HttpReporter.should_stop`
true, and the training loop polls that once per episode.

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
"""

from __future__ import annotations

import logging
import os
import threading
import time
from dataclasses import dataclass, field
from functools import partial
from pathlib import Path

import httpx

from worker.client.http import (
    HELD_RUN,
    Aborted,
    ApiRejected,
    Backoff,
    Connection,
    Retry,
    worker_id,
)
from worker.client.lease import DEFAULT_HEARTBEAT, LeaseKeeper
from worker.client.spool import FILE_KINDS, Item, Outbox
from worker.contract.grids import encode_grid
from worker.contract.numbers import jsonable
from worker.contract.protocol import (
    CHECKPOINT_PATH,
    FINISH_PATH,
    RECORDING_PATH,
    RELEASE_PATH,
    RESULTS_PATH,
    FinishIn,
    ReleaseIn,
    clip_error,
    clip_traceback,
    run_path,
)
from worker.contract.records import Record

log = logging.getLogger("ugarl.worker")

#: Default longest wait before queued records are uploaded: every upload costs
#: the API CPU whatever its size (docs/benchmarks_reporting.md), so batching
#: keeps a co-located API cheap. Checkpoints and full batches
#: (``batch_records``) go at once regardless.
DEFAULT_BATCH_SECONDS = float(os.environ.get("UGARL_BATCH_SECONDS", "3"))


@dataclass(frozen=True)
class ReporterOptions:
    """How a reporter batches, beats and waits (``ugarl worker`` sets the first, second and
    last from its flags)."""

    batch_seconds: float = DEFAULT_BATCH_SECONDS
    heartbeat_seconds: float = DEFAULT_HEARTBEAT
    batch_records: int = 50
    max_request_records: int = 500
    max_request_grids: int = 32
    backoff: Backoff = HELD_RUN
    #: After a signal, how long flushing may wait for the API before the worker exits.
    shutdown_flush_timeout: float = 30.0


@dataclass
class ReporterStats:
    """Counters for logs, tests and the overhead benchmark."""

    records: int = 0
    requests: int = 0
    failed_requests: int = 0
    checkpoints: int = 0
    bytes_checkpoints: int = 0
    bytes_recordings: int = 0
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

    ``conn`` carries the run's lease. Construct it right after the claim; :meth:`start`
    launches the threads. The training thread only calls the
    :class:`worker.core.reporting.Reporter` methods; the claim loop then calls
    :meth:`finish` (flush and post the final status), :meth:`flush` and :meth:`release`
    (shutdown: leave the run for requeue) or :meth:`abort` (lease lost: drop everything),
    and finally :meth:`close`.
    """

    def __init__(
        self,
        conn: Connection,
        run_id: int,
        worker: str | None = None,
        *,
        options: ReporterOptions | None = None,
        spool_dir: Path | None = None,
        env_steps: int = 0,
        episodes: int = 0,
    ) -> None:
        self.conn = conn
        self.run_id = run_id
        self.worker = worker or worker_id()
        self.options = opts = options or ReporterOptions()
        self.outbox = Outbox(run_id, spool_dir, opts.batch_records)

        self._closing = threading.Event()  # sender: exit once drained
        self._aborted = threading.Event()  # everything: stop now, drop what is queued
        self._stop = threading.Event()  # should_stop() for the training loop
        self._finishing = False  # finish or release posted: the heartbeat may now see "lost"
        # A download that may end the run (``download(ends_run=...)``) holds back a "lost"
        # until its answer says whether the server ended the run or the lease went elsewhere.
        self._lost_lock = threading.Lock()
        self._defer_lost = False
        self._deferred_lost: str | None = None

        self.cancelled = False
        self.lost = False
        self.stop_requested = False  # by a signal (claim loop) rather than the API
        #: Training episodes the reporter had seen when it learnt about the
        #: cancellation or lost lease (training stops after the cycle in flight).
        self.stop_ack_episodes: int | None = None
        self.fatal: str | None = None  # set when the API rejected an upload for good
        self.episodes = episodes  # training progress as emitted (for heartbeats)
        self.env_steps = env_steps
        self.acked_episodes = 0  # 1 + highest episode index acknowledged by the API
        self.acked_checkpoint: int | None = None
        self.stats = ReporterStats()
        self._retry = Retry(
            opts.backoff, self._aborted, self._mark_lost, self.stats, f"run {run_id}"
        )
        self.keeper = LeaseKeeper(
            conn,
            run_id,
            self.worker,
            seconds=opts.heartbeat_seconds,
            progress=lambda: (self.env_steps, self.episodes),
            on_cancelled=self._on_cancelled,
            on_lost=self._mark_lost,
            stats=self.stats,
        )
        self._sender_thread: threading.Thread | None = None

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> HttpReporter:
        """Start the sender and heartbeat threads (idempotent)."""
        if self._sender_thread is not None:
            return self
        self._sender_thread = threading.Thread(
            target=self._sender, name=f"ugarl-sender-{self.run_id}", daemon=True
        )
        self._sender_thread.start()
        self.keeper.start()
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
        self._put(Item("episodes", row))
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def evaluation(self, row: Record) -> None:
        t0 = time.perf_counter()
        self._put(Item("evaluations", jsonable(row)))
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def grid(self, grid: Record) -> None:
        t0 = time.perf_counter()
        self._put(Item("grids", encode_grid(grid)))
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def checkpoint(self, path: Path, episode: int) -> None:
        """Queue ``path`` for upload behind every record emitted so far."""
        self._spool_file("checkpoint", path, episode)

    def recording(self, path: Path, episode: int) -> None:
        """Queue the Rerun recording of episodes ``< episode`` (it precedes that checkpoint)."""
        self._spool_file("recording", path, episode)

    def _spool_file(self, kind: str, path: Path, episode: int) -> None:
        t0 = time.perf_counter()
        self._put(self.outbox.spool(kind, path, episode), wake=True)
        self.stats.enqueue_seconds += time.perf_counter() - t0

    def should_stop(self) -> bool:
        """True once cancelled, lost, rejected or signalled (an Event read: train() polls often)."""
        return self._stop.is_set()

    @property
    def stopping(self) -> bool:
        """The same as :meth:`should_stop`, for the claim loop and tests."""
        return self._stop.is_set()

    # ------------------------------------------------------------------ claim loop API

    def request_stop(self) -> None:
        """Stop training at the next cycle boundary (SIGTERM/SIGINT); the run is left for
        requeue."""
        self.stop_requested = True
        self._stop.set()

    def pending(self) -> int:
        """Records and checkpoints not yet acknowledged by the API."""
        return self.outbox.pending()

    def download(
        self,
        template: str,
        what: str,
        accept: frozenset[int],
        ends_run: frozenset[int] = frozenset(),
    ) -> httpx.Response:
        """GET this run's ``template`` path (a checkpoint, a recording) with the upload's retry
        profile: through API outages, unless the lease is lost; ``accept``: statuses returned
        rather than refused.

        ``ends_run``: statuses by which the server says it ended the run itself in answer (a
        checkpoint it cannot serve: it failed the run). Then the reporter ends quietly, and a
        "lost" that a heartbeat brought while the request was in flight was that ending, not a
        lease gone elsewhere; with any other outcome such a "lost" is applied on return.
        """
        with self._lost_lock:
            self._defer_lost, self._deferred_lost = bool(ends_run), None
        try:
            with self.conn.client(timeout=300.0) as client:
                resp = self._retry(
                    lambda: client.get(run_path(template, self.run_id)),
                    what,
                    accept=accept | ends_run,
                )
        except BaseException:
            self._settle_lost(ended=False)
            raise
        self._settle_lost(ended=resp.status_code in ends_run)
        return resp

    def _settle_lost(self, ended: bool) -> None:
        """After a download that may end the run: end quietly if the server ended it, else
        apply a "lost" held back meanwhile."""
        with self._lost_lock:
            why, self._defer_lost, self._deferred_lost = self._deferred_lost, False, None
        if ended:
            self.end_quietly()
        elif why is not None:
            self._mark_lost(why)

    def flush(self, timeout: float | None = None) -> bool:
        """Wait until everything queued so far is acknowledged; False on timeout, abort or lost."""
        deadline = None if timeout is None else time.monotonic() + timeout
        outbox = self.outbox
        outbox.wake.set()
        with outbox.idle:
            while self.pending() and not self._aborted.is_set():
                if deadline is None and self.stop_requested:
                    # A signal arrived while we were waiting for the API: the
                    # worker must exit in bounded time.
                    deadline = time.monotonic() + self.options.shutdown_flush_timeout
                remaining = None if deadline is None else deadline - time.monotonic()
                if remaining is not None and remaining <= 0:
                    return False
                outbox.wake.set()
                outbox.idle.wait(0.5 if remaining is None else min(0.5, remaining))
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
        # A 422 here would leave the run unfinished, so the texts are clipped to the
        # protocol's limits: the head of the message, the tail of the traceback.
        body = FinishIn(
            worker=self.worker,
            status=status,
            error=clip_error(error),
            traceback=clip_traceback(traceback_text),
        ).model_dump()
        try:
            with self.conn.client() as client:
                self._retry(
                    lambda: client.post(run_path(FINISH_PATH, self.run_id), json=body), "finish"
                )
        except (Aborted, ApiRejected) as exc:
            log.error("run %s: finish(%s) not recorded: %s", self.run_id, status, exc)
            return False
        log.info("run %s: finished as %s", self.run_id, status)
        return True

    def release(self) -> bool:
        """Give the run back to the queue now, unfinished (after a flush on a signal); True once
        the API acknowledged it. One try, bounded by the shutdown timeout: if it fails, the
        run is requeued when its lease expires, as before."""
        self._finishing = True  # from here on a "lost" heartbeat is expected
        self.keeper.stop()
        url = run_path(RELEASE_PATH, self.run_id)
        try:
            with self.conn.client(timeout=self.options.shutdown_flush_timeout) as client:
                resp = client.post(url, json=ReleaseIn(worker=self.worker).model_dump())
        except httpx.HTTPError as exc:
            log.warning(
                "run %s: release failed (%s); requeued when its lease expires", self.run_id, exc
            )
            return False
        if resp.status_code != 200:
            log.warning(
                "run %s: release refused (HTTP %s %s); requeued when its lease expires",
                self.run_id, resp.status_code, resp.text[:200],
            )  # fmt: skip
            return False
        return True

    def end_quietly(self) -> None:
        """:meth:`abort`, and no "lease lost" warning later: the server ended the run itself."""
        self._finishing = True
        self.abort()

    def abort(self) -> None:
        """Stop both threads now and drop everything queued (the lease is gone or we must exit)."""
        self._aborted.set()
        self._stop.set()
        self.outbox.wake.set()
        self.keeper.stop()
        self.outbox.notify()

    def close(self, timeout: float = 10.0) -> None:
        """Stop the threads (after :meth:`finish`/:meth:`flush`, or dropping what is left)."""
        self._closing.set()
        self.keeper.stop()
        if self.pending():
            # Whatever is still queued cannot be delivered by a reporter that
            # is going away; the run's lease expiry and resume re-create it.
            self._aborted.set()
        self.outbox.wake.set()
        if self._sender_thread is not None:
            self._sender_thread.join(timeout)
        self.keeper.join(timeout)
        self.outbox.remove()

    # ------------------------------------------------------------------ internals

    def _put(self, item: Item, wake: bool = False) -> None:
        if self._aborted.is_set() or self.fatal:
            return
        self.stats.records += item.kind not in FILE_KINDS
        self.outbox.put(item, wake)

    def _mark_lost(self, why: str) -> None:
        if self._finishing:
            return  # a finished run is not ours any more; that is expected
        with self._lost_lock:
            if self._defer_lost:
                self._deferred_lost = self._deferred_lost or why
                return
        if not self.lost:
            log.warning("run %s: lease lost (%s); stopping without finishing", self.run_id, why)
        self.lost = True
        if self.stop_ack_episodes is None:
            self.stop_ack_episodes = self.episodes
        self.abort()

    def _sender(self) -> None:
        try:
            self._sender_loop()
        finally:
            self.stats.sender_cpu_seconds = time.thread_time()

    def _sender_loop(self) -> None:
        with self.conn.client() as client:
            try:
                while not self._aborted.is_set():
                    self.outbox.wake.wait(self.options.batch_seconds)
                    self.outbox.wake.clear()
                    self._drain(client)
                    if self._closing.is_set() and not self.outbox.queued():
                        break
            except Aborted:
                pass
            except ApiRejected as exc:
                log.error("run %s: %s; stopping the run", self.run_id, exc)
                self._give_up(str(exc))
            except Exception as exc:  # a bug here must not hang the run silently
                log.exception("run %s: sender thread crashed", self.run_id)
                self._give_up(f"reporter sender crashed: {type(exc).__name__}: {exc}")
            finally:
                self.outbox.notify()

    def _give_up(self, why: str) -> None:
        """The API refuses our records for good: stop training; the claim loop posts ``failed``."""
        with self.outbox.idle:
            self.fatal = why
            self.outbox.drop()
            self._stop.set()

    def _drain(self, client: httpx.Client) -> None:
        opts = self.options
        while self.outbox.queued() and not self._aborted.is_set():
            batch, n = self.outbox.take_batch(opts.max_request_records, opts.max_request_grids)
            if n:
                # ResultsIn's fields; the records go as the loop emitted them (the API
                # validates them: a rejected batch stops the run, see _give_up).
                body = {"worker": self.worker, **batch}
                send = partial(client.post, run_path(RESULTS_PATH, self.run_id), json=body)
                self._retry(send, f"upload of {n} records")
                if batch["episodes"]:
                    self.acked_episodes = max(
                        self.acked_episodes,
                        1 + max(r.get("episode", -1) for r in batch["episodes"]),
                    )
                self.outbox.done(n)
            item = self.outbox.take_file()
            if item is not None:
                # A superseded file is skipped: the newer one queued behind
                # it still goes after its rows, and an outage costs one upload.
                if item.superseded:
                    pass
                elif item.kind == "checkpoint":
                    self._upload_checkpoint(client, item)
                else:
                    self._upload_recording(client, item)
                self.outbox.done(1)

    def _put_file(self, client: httpx.Client, template: str, item: Item) -> httpx.Response:
        path, episode = item.payload
        # Re-read per attempt: the file stays on disk until acknowledged.
        return client.put(
            run_path(template, self.run_id),
            params={"episode": episode, "worker": self.worker},
            content=path.read_bytes(),
            headers={"Content-Type": "application/octet-stream"},
        )

    def _upload_checkpoint(self, client: httpx.Client, item: Item) -> None:
        path, episode = item.payload
        try:
            size = path.stat().st_size
            self._retry(
                lambda: self._put_file(client, CHECKPOINT_PATH, item),
                f"checkpoint upload (episode {episode})",
            )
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

    def _upload_recording(self, client: httpx.Client, item: Item) -> None:
        path, episode = item.payload
        try:
            size = path.stat().st_size
            self._retry(
                lambda: self._put_file(client, RECORDING_PATH, item),
                f"recording upload (episode {episode})",
            )
        except FileNotFoundError:
            return  # superseded (and deleted) by a newer recording while we retried
        except ApiRejected as exc:
            # The recording is a view of the run, not its data: keep training.
            log.error("run %s: recording at episode %d refused: %s", self.run_id, episode, exc)
        else:
            self.stats.bytes_recordings += size
        path.unlink(missing_ok=True)

    def _on_cancelled(self) -> None:
        self.cancelled = True
        self.stop_ack_episodes = self.episodes
        self._stop.set()
        log.info(
            "run %s: cancellation received after %d episodes (%d env steps)",
            self.run_id,
            self.episodes,
            self.env_steps,
        )
