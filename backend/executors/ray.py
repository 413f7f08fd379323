"""The Ray executor: every queued run becomes one Ray task on a cluster (``--executor ray``).

A scheduler thread in the server keeps queued runs flowing to the cluster:

- **Submit.** Oldest queued run first, while the cluster's free CPUs (``ray.available_resources``
  minus what tasks already submitted but not yet started will take) cover the run's request:
  2 CPUs for ``pipeline=True`` (learner + collector process), else 1, or ``ray_cpus_per_run``.
  One more task may wait in Ray's own queue, so a freed slot is taken without waiting for the
  next tick and an autoscaler sees the demand. The count in flight is never fixed.
- **Task.** :func:`train_run` is ``ugarl worker`` for exactly one run
  (``worker.client.task.run_one``): it claims that run id over HTTP with its node id, node IP
  and task id (shown on the run page) and trains it, so leases, heartbeats, checkpoints and
  resume work exactly as for any worker and the server stays the only database writer. Ray
  does not retry it (``max_retries=0``): the run's lease decides what happens to a lost attempt.
- **Cancel.** A cancel requested in the API sends ``ray.cancel`` (a KeyboardInterrupt, which the
  worker takes as a stop signal: it flushes and stops at the next episode), forced after
  ``ray_cancel_grace_seconds``; once the task is gone the run ends ``cancelled``.
- **Dead node.** The task dies with its node, its heartbeats stop, the lease expires and the
  run is requeued (``attempts`` + 1); the next task resumes it from its last checkpoint on any
  live node.

This module imports Ray at the top: it is imported only when the server runs ``--executor ray``.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import ray
from sqlalchemy import select

from backend.db import Database
from backend.models import Run
from backend.settings import Settings
from backend.storage import leases

log = logging.getLogger("ugarl.ray")

#: Seconds between scheduler passes (submit, reap, cancel, resources).
TICK_SECONDS = 0.5
#: Tasks that die before claiming their run this many times in a row fail it.
MAX_UNCLAIMED_FAILURES = 3
#: Resource keys worth showing in ``/api/health`` (Ray also lists one ``node:<ip>`` per node).
SHOWN_RESOURCES = ("CPU", "GPU", "memory", "object_store_memory")


def cpus_for(config: dict[str, Any], override: float | None) -> float:
    """CPUs one run asks for: the override, else the processes its config starts."""
    if override is not None:
        return float(override)
    return 2.0 if config.get("pipeline", True) else 1.0


LOOPBACK = ("127.0.0.1", "localhost", "::1", "[::1]")


def _stay_on_loopback() -> None:
    """Keep a driver of a loopback cluster on 127.0.0.1.

    ``ray.init`` turns 127.0.0.1 (in ``address`` and ``_node_ip_address``) into this machine's
    LAN address unless Ray runs in its single-machine mode (``ray._private.services.
    resolve_ip_for_localhost``); that mode is a module constant, read at every call.
    """
    from ray._private import ray_constants

    ray_constants.ENABLE_RAY_CLUSTER = False
    os.environ[ray_constants.ENABLE_RAY_CLUSTERS_ENV_VAR] = "0"  # for the processes it starts


# --------------------------------------------------------------------------- the task


def train_run(api: str, token: str | None, run_id: int, heartbeat: float) -> str:
    """Ray task body: ``ugarl worker`` for exactly run ``run_id``, placed on this node."""
    from worker.client.task import run_one

    ctx = ray.get_runtime_context()
    placement = {
        "node_id": ctx.get_node_id(),
        "node_ip": ray.util.get_node_ip_address(),
        "task_id": ctx.get_task_id(),
    }
    return run_one(api, token, run_id, placement, heartbeat)


# --------------------------------------------------------------------------- scheduler


@dataclass
class _InFlight:
    """One submitted task and what the scheduler knows about it."""

    run_id: int
    ref: ray.ObjectRef
    task_id: str
    cpus: float
    submitted: float = field(default_factory=time.monotonic)
    started: bool = False  # the task claimed its run
    cancel_sent: float | None = None  # monotonic time of the first ray.cancel
    forced: bool = False


@dataclass
class _RunView:
    status: str
    cancel_requested: bool
    task_id: str | None


class RayExecutor:
    """Hands queued runs to a Ray cluster; see the module docstring."""

    kind = "ray"

    def __init__(self, settings: Settings, api_url: str, token: str | None) -> None:
        self.settings = settings
        self.api_url = api_url
        self.token = token
        self.address = settings.ray_address
        self.heartbeat = min(10.0, settings.lease_seconds / 3)
        self.db = Database.open(settings.database_url)
        self.inflight: dict[int, _InFlight] = {}
        self.unclaimed_failures: dict[int, int] = {}
        self.stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._snapshot: dict[str, Any] = {"kind": "ray", "connected": False}
        self._task = ray.remote(max_retries=0, retry_exceptions=False)(train_run)

    # ------------------------------------------------------------------ lifecycle

    def connect(self) -> None:
        """Join the cluster at ``ray_address``, or start a private one on this machine."""
        if ray.is_initialized():
            return
        # Every run's worker log reaches the server's log, not "repeated 3x across cluster".
        os.environ.setdefault("RAY_DEDUP_LOGS", "0")
        kwargs: dict[str, Any] = {"namespace": "ugarl", "log_to_driver": True}
        if self.address is None:
            # A private single-machine Ray: no dashboard, loopback only, stops with the server.
            kwargs.update(num_cpus=os.cpu_count() or 1, include_dashboard=False)
        else:
            kwargs["address"] = self.address
        if self.address is None or self.address.rsplit(":", 1)[0] in LOOPBACK:
            _stay_on_loopback()
            kwargs["_node_ip_address"] = "127.0.0.1"
        info = ray.init(**kwargs)
        self.address = self.address or getattr(info, "address_info", {}).get("gcs_address")
        log.info("connected to Ray at %s", self.address)

    def start(self) -> None:
        self.connect()
        self._refresh_resources()
        self._thread = threading.Thread(target=self._loop, name="ugarl-ray", daemon=True)
        self._thread.start()

    def stop(self, wait: bool = True) -> None:
        """Stop submitting; running tasks stop like SIGTERMed workers (flush, left for requeue)."""
        if self.stopping.is_set():
            return
        self.stopping.set()
        if self._thread is not None:
            self._thread.join(10)
        refs = [f.ref for f in self.inflight.values()]
        for ref in refs:
            with contextlib.suppress(Exception):
                ray.cancel(ref)
        if wait and refs:
            _, left = ray.wait(
                refs, num_returns=len(refs), timeout=self.settings.ray_cancel_grace_seconds
            )
            for ref in left:
                with contextlib.suppress(Exception):
                    ray.cancel(ref, force=True)
        self.inflight.clear()
        with contextlib.suppress(Exception):
            ray.shutdown()
        self.db.dispose()

    def kill(self) -> None:
        """Second Ctrl-C: kill the tasks at once."""
        self.stopping.set()
        for f in list(self.inflight.values()):
            with contextlib.suppress(Exception):
                ray.cancel(f.ref, force=True)

    def has_workers(self) -> bool:
        """Whether stopping the server has tasks to wait for."""
        return bool(self.inflight)

    def health(self) -> dict[str, Any]:
        """The executor and the cluster's resources as of the last scheduler pass."""
        return dict(self._snapshot)

    # ------------------------------------------------------------------ the loop

    def _loop(self) -> None:
        last_logged = 0.0
        while not self.stopping.wait(TICK_SECONDS):
            try:
                self.tick()
            except Exception:
                self._snapshot = {**self._snapshot, "connected": False}
                if time.monotonic() - last_logged > 30:  # e.g. the head is down: once, not 2/s
                    log.exception("Ray scheduler pass failed")
                    last_logged = time.monotonic()

    def tick(self) -> None:
        """One pass: reap finished tasks, pass cancels on, submit what fits."""
        views = self._views(list(self.inflight))
        self._reap(views)
        self._cancel(views)
        self._refresh_resources()
        self._submit()

    def _views(self, run_ids: list[int]) -> dict[int, _RunView]:
        if not run_ids:
            return {}
        with self.db.read() as s:
            rows = s.execute(
                select(Run.id, Run.status, Run.cancel_requested, Run.task_id).where(
                    Run.id.in_(run_ids)
                )
            ).all()
        return {r.id: _RunView(r.status, bool(r.cancel_requested), r.task_id) for r in rows}

    def _reap(self, views: dict[int, _RunView]) -> None:
        refs = [f.ref for f in self.inflight.values()]
        if not refs:
            return
        done, _ = ray.wait(refs, num_returns=len(refs), timeout=0, fetch_local=True)
        done_ids = {ref.task_id().hex() for ref in done}
        for run_id, f in list(self.inflight.items()):
            view = views.get(run_id)
            if view is not None and view.task_id == f.task_id:
                f.started = True
            if f.task_id not in done_ids:
                if f.started and view is not None and view.status == "queued":
                    # The lease expired (e.g. the node is unreachable): that attempt is over.
                    log.warning("run %s: task %s lost its lease; killing it", run_id, f.task_id)
                    with contextlib.suppress(Exception):
                        ray.cancel(f.ref, force=True)
                    del self.inflight[run_id]
                continue
            del self.inflight[run_id]
            try:
                outcome = ray.get(f.ref, timeout=0)
                log.info("run %s: task %s ended: %s", run_id, f.task_id, outcome)
                self.unclaimed_failures.pop(run_id, None)
            except Exception as exc:
                self._task_failed(run_id, f, view, exc)
            if f.cancel_sent is not None:
                with self.db.write() as s:
                    if leases.end_stopped_task(s, run_id, f.task_id) is not None:
                        log.info("run %s: cancelled (task %s stopped)", run_id, f.task_id)

    def _task_failed(
        self, run_id: int, f: _InFlight, view: _RunView | None, exc: BaseException
    ) -> None:
        if isinstance(exc, ray.exceptions.TaskCancelledError):
            log.info("run %s: task %s cancelled", run_id, f.task_id)
            return
        log.warning("run %s: task %s failed: %s", run_id, f.task_id, exc)
        if view is None or view.status != "queued" or f.started:
            return  # a claimed run: its lease decides (requeue and resume, or fail)
        n = self.unclaimed_failures.get(run_id, 0) + 1
        self.unclaimed_failures[run_id] = n
        if n >= MAX_UNCLAIMED_FAILURES:
            error = f"Ray task failed {n} times before it could claim the run: {exc}"
            with self.db.write() as s:
                leases.fail_unclaimed(s, run_id, error)
            self.unclaimed_failures.pop(run_id, None)

    def _cancel(self, views: dict[int, _RunView]) -> None:
        now = time.monotonic()
        grace = self.settings.ray_cancel_grace_seconds
        for run_id, f in self.inflight.items():
            view = views.get(run_id)
            if view is None:  # deleted
                wanted = True
            elif f.started:  # a finished run's task ends by itself
                wanted = view.status == "running" and view.cancel_requested
            else:  # waiting for a run that was cancelled, or that another worker took
                wanted = view.status != "queued"
            if not wanted:
                continue
            if f.cancel_sent is None:
                log.info("run %s: cancelling task %s", run_id, f.task_id)
                f.cancel_sent = now
                with contextlib.suppress(Exception):
                    ray.cancel(f.ref)
            elif not f.forced and now - f.cancel_sent > grace:
                log.warning("run %s: task %s still running %.0f s after cancel; killing it",
                            run_id, f.task_id, grace)  # fmt: skip
                f.forced = True
                with contextlib.suppress(Exception):
                    ray.cancel(f.ref, force=True)

    def _refresh_resources(self) -> None:
        total = ray.cluster_resources()
        free = ray.available_resources()
        nodes = [n for n in ray.nodes() if n.get("Alive")]
        self._snapshot = {
            "kind": "ray",
            "connected": True,
            "address": self.address,
            "nodes": len(nodes),
            "resources": {
                "total": {k: total[k] for k in SHOWN_RESOURCES if k in total},
                "available": {k: free[k] for k in SHOWN_RESOURCES if k in free},
            },
            "tasks": {
                "running": sum(f.started for f in self.inflight.values()),
                "waiting": sum(not f.started for f in self.inflight.values()),
            },
            "cpus_per_run": self.settings.ray_cpus_per_run,
        }
        self._free_cpus = float(free.get("CPU", 0.0))
        self._max_node_cpus = max((float(n["Resources"].get("CPU", 0)) for n in nodes), default=0)

    def _submit(self) -> None:
        # Free CPUs not yet promised to a submitted task that has not started.
        free = self._free_cpus - sum(f.cpus for f in self.inflight.values() if not f.started)
        waiting = sum(not f.started for f in self.inflight.values())
        with self.db.read() as s:
            queued = s.execute(
                select(Run.id, Run.config)
                .where(Run.status == "queued", Run.id.not_in(list(self.inflight) or [0]))
                .order_by(Run.id)
                .limit(64)
            ).all()
        for run_id, config in queued:
            cpus = cpus_for(config, self.settings.ray_cpus_per_run)
            # A request larger than every node still goes to Ray (an autoscaler may add one).
            if cpus <= free + 1e-9:
                free -= cpus
            elif waiting < 1:
                waiting += 1
            else:
                break
            self._submit_one(run_id, cpus)

    def _submit_one(self, run_id: int, cpus: float) -> None:
        ref = self._task.options(num_cpus=cpus, name=f"ugarl-run-{run_id}").remote(
            self.api_url, self.token, run_id, self.heartbeat
        )
        f = _InFlight(run_id, ref, ref.task_id().hex(), cpus)
        self.inflight[run_id] = f
        log.info("run %s: submitted as Ray task %s (%g CPUs)", run_id, f.task_id, cpus)
