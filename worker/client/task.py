"""One queued run, claimed by id, in a process that lives on: the body of a Ray task.

``backend/executors/ray.py`` submits :func:`run_one` for each queued run; ``ugarl worker``
(``worker/cli/worker.py``) is the same loop for whatever the queue holds. Both log through
:func:`setup_logging`, tagged with the worker id.
"""

from __future__ import annotations

import logging
import signal
import sys

from worker.client.claim import Worker, WorkerOptions
from worker.client.http import worker_id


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


def run_one(
    api: str, token: str | None, run_id: int, placement: dict[str, str], heartbeat: float
) -> str:
    """``ugarl worker`` for exactly run ``run_id`` in a process that lives on (a Ray task).

    SIGINT (``ray.cancel``) and SIGTERM stop the run at the next episode after flushing, as
    in ``ugarl worker``; the process's own handlers come back afterwards.
    """
    import worker.core.train  # noqa: F401  load torch and MuJoCo before holding a lease

    setup_logging()
    runner = Worker(WorkerOptions(api=api, token=token, once=True, heartbeat=heartbeat))
    previous = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)}
    runner.install_signal_handlers()
    try:
        return runner.claim_run(run_id, placement)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
