"""The dashboard's Fig. 2 job: ``ugarl bnn moons --json`` in a child process, one at a time.

Bounded by construction: at most one job runs per server (a second request while one runs
is refused with 409), its request is a :class:`worker.contract.bnn.MoonsConfig` (whose caps
bound n_samples, grid, samples and steps), it runs with one torch/BLAS thread, and it is
killed after :data:`TIMEOUT_SECONDS`. The child process keeps torch out of the API process
and lets a job be cancelled. Only the latest job (its progress and result) is kept.
"""

from __future__ import annotations

import atexit
import json
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

from worker.contract.bnn import MOON_LABELS, MoonsConfig

ROOT = Path(__file__).resolve().parents[1]
#: A job still running after this long is killed (the default grid trains in ~10-30 s).
TIMEOUT_SECONDS = 180.0
#: Most bytes of the child's stderr kept for a failed job's message.
STDERR_TAIL = 2000


class JobBusy(Exception):
    """A Fig. 2 job is already running."""


class MoonsJobs:
    """The latest Fig. 2 job of this server process and its child process."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._proc: subprocess.Popen[str] | None = None
        self._job: dict[str, Any] | None = None
        self._result: dict[str, Any] | None = None
        self._counter = 0
        atexit.register(self.cancel)

    def start(self, cfg: MoonsConfig) -> dict[str, Any]:
        """Start a job for ``cfg``; :class:`JobBusy` while another one runs."""
        with self._lock:
            if self._job is not None and self._job["status"] == "running":
                raise JobBusy(f"job {self._job['id']} is still running")
            self._counter += 1
            cmd = [sys.executable, "-m", "ugarl.main", "bnn", "moons", "--json"]
            for name, value in cfg.model_dump().items():
                flag = f"--{name.replace('_', '-')}"
                cmd += [flag, ",".join(value) if name == "models" else str(value)]
            self._proc = subprocess.Popen(
                cmd,
                cwd=ROOT,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )
            self._result = None
            self._job = {
                "id": self._counter,
                "status": "running",
                "config": cfg.model_dump(),
                "progress": [
                    {"model": m, "label": MOON_LABELS[m], "fraction": 0.0, "done": False}
                    for m in cfg.models
                ],
                "error": None,
                "started_at": time.time(),
                "finished_at": None,
            }
            threading.Thread(
                target=self._follow, args=(self._proc, self._counter), daemon=True
            ).start()
            started = self.state()
            assert started is not None  # the job set above
            return started

    def _follow(self, proc: subprocess.Popen[str], job_id: int) -> None:
        timer = threading.Timer(TIMEOUT_SECONDS, proc.kill)
        timer.daemon = True
        timer.start()
        result = None
        assert proc.stdout is not None and proc.stderr is not None
        for line in proc.stdout:
            try:
                event = json.loads(line)
            except json.JSONDecodeError:
                continue
            if event.get("event") == "progress":
                with self._lock:
                    if self._job is not None and self._job["id"] == job_id:
                        for p in self._job["progress"]:
                            if p["model"] == event["model"]:
                                keys = ("fraction", "done", "seconds", "accuracy", "auroc")
                                p.update({k: event[k] for k in keys if k in event})
            elif event.get("event") == "result":
                result = event["result"]
        stderr = proc.stderr.read()[-STDERR_TAIL:]
        rc = proc.wait()
        timer.cancel()
        with self._lock:
            if self._job is None or self._job["id"] != job_id:
                return
            self._job["finished_at"] = time.time()
            if self._job["status"] == "cancelled":
                return
            if rc == 0 and result is not None:
                self._job["status"] = "succeeded"
                self._result = result
            else:
                self._job["status"] = "failed"
                elapsed = self._job["finished_at"] - self._job["started_at"]
                why = (
                    f"killed after {TIMEOUT_SECONDS:.0f} s"
                    if elapsed >= TIMEOUT_SECONDS
                    else f"exit code {rc}"
                )
                self._job["error"] = f"{why}: {stderr.strip()}" if stderr.strip() else why

    def state(self) -> dict[str, Any] | None:
        """The latest job's status and progress (None before the first)."""
        if self._job is None:
            return None
        job = {**self._job, "progress": [dict(p) for p in self._job["progress"]]}
        end = job["finished_at"] or time.time()
        job["elapsed"] = end - job["started_at"]
        return job

    def result(self) -> dict[str, Any] | None:
        """The latest succeeded job's figure data."""
        return self._result

    def cancel(self) -> bool:
        """Kill the running job; False when none runs."""
        with self._lock:
            if self._job is None or self._job["status"] != "running" or self._proc is None:
                return False
            self._job["status"] = "cancelled"
            self._proc.kill()
            return True


def jobs_of(state: Any) -> MoonsJobs:
    """The app's job holder (``app.state.bnn_jobs``), created on first use."""
    jobs = getattr(state, "bnn_jobs", None)
    if jobs is None:
        jobs = MoonsJobs()
        state.bnn_jobs = jobs
    return jobs
