"""Executors: what runs the server's own workers. ``ugarl serve`` starts one and stops it.

``local`` (default): N worker subprocesses of this machine; ``ray``: one Ray task per queued run
on a cluster (``backend/executors/ray.py``, docs/ray.md). Only the Ray executor imports Ray.

An executor owns worker processes that claim runs over the HTTP API like any
remote worker; the server only starts it, asks whether it has live workers, and
stops it (gracefully, or at once on a second Ctrl-C).
"""

from __future__ import annotations

from typing import Any, Protocol


class Executor(Protocol):
    """What ``backend.serve`` needs from an executor."""

    def start(self) -> None:
        """Start the workers; returns once they are spawned."""

    def stop(self, wait: bool = True) -> None:
        """Ask the workers to stop (SIGTERM: they flush and finish); ``wait`` for them."""

    def kill(self) -> None:
        """Stop the workers at once (SIGKILL)."""

    def has_workers(self) -> bool:
        """Whether any worker was started (the server then stops them before itself)."""

    def health(self) -> dict[str, Any]:
        """``GET /api/health``'s ``executor``: its kind and what it runs on."""
