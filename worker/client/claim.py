"""The claim loop of ``ugarl worker``: claim a queued run, train it, report it, repeat.

One worker process trains one run at a time in its main thread (so SIGTERM and
SIGINT reach it between episodes); the network work of a run happens on the
threads of its :class:`worker.client.reporter.HttpReporter`. A first signal
stops training at the next cycle boundary (after the cycle in flight, where the
checkpoint resumes exactly: ``worker.core.train.Trainer.run``), flushes and leaves
the run for requeue; a second one exits without waiting for the API.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import shutil
import signal
import sys
import tempfile
import threading
import traceback
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from worker.client.http import (
    CLAIM_RUN,
    CREDENTIAL_STATUS,
    Aborted,
    Connection,
    error_detail,
    polling,
    worker_id,
)
from worker.client.lease import DEFAULT_HEARTBEAT
from worker.client.reporter import DEFAULT_BATCH_SECONDS, HttpReporter, ReporterOptions
from worker.contract.compat import vocabulary
from worker.contract.naming import recording_id
from worker.contract.protocol import (
    CHECKPOINT_PATH,
    CLAIM_PATH,
    CONFIG_VOCABULARY_HEADER,
    RECORDING_PATH,
    ClaimIn,
    ClaimOut,
)
from worker.contract.records import (
    CHECKPOINT_EPISODE_HEADER,
    CHECKPOINT_SHA256_HEADER,
    LOCAL_POOL_ENV,
)
from worker.contract.version import code_version

#: Sent with every claim: the server hands this worker only runs its code can read.
READS = {CONFIG_VOCABULARY_HEADER: json.dumps(vocabulary(), separators=(",", ":"))}

log = logging.getLogger("ugarl.worker")

#: Default seconds between claims while the queue is empty.
DEFAULT_POLL = float(os.environ.get("UGARL_POLL_SECONDS", "2"))


class CheckpointGone(RuntimeError):
    """The server cannot serve the run's checkpoint (410) and has failed the run."""


class CheckpointCorrupted(RuntimeError):
    """The downloaded checkpoint's bytes do not match the checksum the server sent."""


def error_text(exc: BaseException) -> str:
    """``Type: message`` in one line for the run's ``error`` (the traceback has the rest).

    A multi-line message (e.g. a child process's traceback wrapped by the
    collector) is summarised by its last line, which names the original error.
    """
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return f"{type(exc).__name__}: {lines[-1] if lines else ''}".rstrip(": ")


def _signalled_collector(exc: BaseException) -> bool:
    """Whether ``exc`` says the collector process was ended by a signal."""
    pipeline = sys.modules.get("worker.core.pipeline")  # loaded with train(); no torch here
    return (
        pipeline is not None and isinstance(exc, pipeline.CollectorDied) and exc.signal is not None
    )


_AT_FORK_REGISTERED = False


def _default_signals() -> None:
    """In a forked child: SIGTERM and SIGINT back to their default actions."""
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    signal.signal(signal.SIGINT, signal.SIG_DFL)


@dataclass
class WorkerOptions:
    api: str
    token: str | None = None  # the worker credential (--worker-token, else --token)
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
            # of this object). The collector then ignores both signals on purpose,
            # leaving them to this process, and dies with it (worker/core/pipeline.py).
            os.register_at_fork(after_in_child=_default_signals)
            _AT_FORK_REGISTERED = True

    def _on_signal(self, signum: int, frame: object) -> None:
        self._signals += 1
        name = signal.Signals(signum).name
        if self._signals == 1:
            log.info("%s: stopping after the current cycle, flushing, then exiting", name)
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
        # `pool`: set when started by `ugarl serve` (docs/api.md, leases).
        body = ClaimIn(
            worker=self.id, code_version=version, pool=os.environ.get(LOCAL_POOL_ENV) or None
        ).model_dump(exclude_none=True)
        waits = polling(self.opts.poll).waits()
        with Connection(self.opts.api, self.opts.token).client() as client:
            while not self.shutdown.is_set():
                try:
                    resp = client.post(CLAIM_PATH, json=body, headers=READS)
                except httpx.TransportError as exc:
                    delay = next(waits)
                    log.warning("claim failed (%s); retrying in %.1f s", exc, delay)
                    self.shutdown.wait(delay)
                    continue
                waits = polling(self.opts.poll).waits()
                if resp.status_code == 204:
                    if self.opts.once:
                        log.info("nothing queued; exiting (--once)")
                        return 0
                    self.shutdown.wait(self.opts.poll)
                    continue
                if resp.status_code >= 400:
                    log.error("claim: HTTP %s %s", resp.status_code, resp.text[:500])
                    if resp.status_code in CREDENTIAL_STATUS:
                        return 2  # nothing is held yet: a wrong token will not fix itself
                    self.shutdown.wait(self.opts.poll)
                    continue
                claim = ClaimOut[dict[str, Any]].model_validate(resp.json()).model_dump()
                self.run_claim(claim)
                self.runs_done += 1
                if self.opts.once:
                    break
        log.info("worker %s exiting", self.id)
        return 0

    def claim_run(self, run_id: int, placement: dict[str, str] | None = None) -> str:
        """Claim queued run ``run_id`` (an executor's task) and train it; what happened.

        ``placement`` (``node_id``, ``node_ip``, ``task_id``) is stored on the run.
        """
        body = ClaimIn(
            worker=self.id, code_version=code_version(), run_id=run_id, **(placement or {})
        ).model_dump(exclude_none=True)
        waits = CLAIM_RUN.waits()
        with Connection(self.opts.api, self.opts.token).client() as client:
            while True:
                if self.shutdown.is_set():
                    return "stopped before claiming"
                try:
                    resp = client.post(CLAIM_PATH, json=body, headers=READS)
                    break
                except httpx.TransportError:
                    delay = next(waits, None)
                    if delay is None:
                        raise
                    self.shutdown.wait(delay)
        if resp.status_code == 204:
            log.info("run %s is not queued any more; nothing to train", run_id)
            return f"run {run_id} is not queued any more"
        resp.raise_for_status()
        return self.run_claim(ClaimOut[dict[str, Any]].model_validate(resp.json()).model_dump())

    def run_claim(self, claim: dict[str, Any]) -> str:
        """Train one claimed run end to end; returns what happened (for logs and tests)."""
        run = claim["run"]
        run_id = int(run["id"])
        work = Path(tempfile.mkdtemp(prefix=f"ugarl-run{run_id}-", dir=self.opts.work_dir))
        rep = HttpReporter(
            Connection(self.opts.api, self.opts.token, claim.get("lease")),
            run_id,
            self.id,
            options=ReporterOptions(
                batch_seconds=self.opts.batch_seconds,
                heartbeat_seconds=self.opts.heartbeat,
                shutdown_flush_timeout=self.opts.shutdown_flush_timeout,
            ),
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
            ckpt = claim.get("checkpoint")
            resume = self._download_checkpoint(rep, work, ckpt["episode"]) if ckpt else None
            if resume is not None and cfg.record != "off":
                self._download_recording(rep, work / "out")
            if not rep.stopping:
                out, name = work / "out", recording_id(rep.run_id)
                result = train(cfg, out=out, reporter=rep, resume=resume, recording_id=name)
        except Aborted:
            pass
        except CheckpointGone as exc:
            log.error("run %s: %s; the server failed the run, nothing to train", rep.run_id, exc)
            return "not resumed: the server's checkpoint is unusable (the run is failed)"
        except Exception as exc:
            if self.shutdown.is_set() and _signalled_collector(exc):
                # A signal to the whole process group reached the collector too (before it
                # could ignore it): an interruption like ours, resumed from the checkpoint.
                log.warning("run %s: %s during shutdown; leaving it for requeue", rep.run_id, exc)
                rep.request_stop()
            else:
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
            # Give the run back (queued at once), resumed from the checkpoint we flush now;
            # if that fails it stays `running` until its lease expires (or the server restarts).
            flushed = rep.flush(self.opts.shutdown_flush_timeout)
            if flushed and rep.release():
                return "interrupted, requeued (flushed)"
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

    def _download_checkpoint(self, rep: HttpReporter, work: Path, episode: int) -> Path | None:
        """Fetch the run's latest checkpoint into ``work``; None if the API has none.

        The file is named after the checkpoint, so an error loading it names it too. The
        server checks size and checksum before sending (410 and the run fails otherwise);
        the bytes received are checked against the same SHA-256.
        """
        dest = work / f"run{rep.run_id}-checkpoint-episode{episode}.pt"
        resp = rep.download(
            CHECKPOINT_PATH,
            "checkpoint download",
            accept=frozenset({404}),
            ends_run=frozenset({410}),  # the server failed the run itself; our lease is not lost
        )
        if resp.status_code == 410:
            raise CheckpointGone(str(error_detail(resp)))
        if resp.status_code == 404:
            # Training is deterministic, so starting over re-creates identical rows.
            log.warning("run %s: the claim promised a checkpoint but there is none", rep.run_id)
            return None
        expected = resp.headers.get(CHECKPOINT_SHA256_HEADER)
        if expected and hashlib.sha256(resp.content).hexdigest() != expected:
            raise CheckpointCorrupted(
                f"run {rep.run_id}: the checkpoint at episode {episode} arrived with another "
                "SHA-256 than the server recorded at upload"
            )
        dest.write_bytes(resp.content)
        log.info(
            "run %s: resuming from checkpoint at episode %s (%.1f kB)",
            rep.run_id,
            resp.headers.get(CHECKPOINT_EPISODE_HEADER),
            len(resp.content) / 1e3,
        )
        return dest

    def _download_recording(self, rep: HttpReporter, out: Path) -> None:
        """Fetch the recording that matches the run's checkpoint, so the resumed run
        continues it; without one the recording restarts at the checkpoint's episode."""
        from worker.core.recording import RECORDING

        resp = rep.download(RECORDING_PATH, "recording download", accept=frozenset({404}))
        if resp.status_code == 404:
            log.warning("run %s: no recording matches the checkpoint", rep.run_id)
            return
        out.mkdir(parents=True, exist_ok=True)
        (out / RECORDING).write_bytes(resp.content)
