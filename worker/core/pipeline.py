"""Where the collector runs: in the trainer's process, or in a child process beside it.

- :class:`InlineCollector` runs the collector in the trainer's process
  (``pipeline=False``): collect, then learn, one after the other.
- :class:`ProcessCollector` runs it in a child process (``pipeline=True``), so
  MuJoCo steps on one core while the learner's update burst runs on the other.
  A process and not a thread: both sides are Python-heavy, and two threads
  fighting over the GIL are slower than no overlap at all.

Both expose ``submit`` / ``result`` / ``state_dict`` / ``load_state_dict`` /
``close`` and a ``stop`` flag, so the trainer does not know which one it has.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import traceback
from multiprocessing.connection import Connection
from typing import Any

from worker.contract.config import TrainConfig
from worker.core.collector import Collected, Collector
from worker.core.processes import collector_process


class _Flag:
    """A plain stop flag with the ``is_set`` interface of ``multiprocessing.Event``."""

    def __init__(self) -> None:
        self._set = False

    def set(self) -> None:
        self._set = True

    def is_set(self) -> bool:
        return self._set


class InlineCollector:
    """Runs the collector in this process (``pipeline=False``)."""

    def __init__(self, cfg: TrainConfig) -> None:
        self.collector = Collector(cfg)
        self.stop = _Flag()
        self._pending: Collected | None = None

    def submit(self, policy: dict[str, Any], episodes: int, env_steps: int) -> None:
        self.collector.load_policy(policy)
        self._pending = self.collector.collect(episodes, env_steps, self.stop)

    def result(self) -> Collected:
        assert self._pending is not None, "result() without submit()"
        got, self._pending = self._pending, None
        return got

    def state_dict(self) -> dict[str, Any]:
        return self.collector.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.collector.load_state_dict(state)

    def close(self) -> None:
        self.collector.close()


def _die_with_parent(parent_pid: int) -> None:
    """Ask Linux to SIGKILL this process when its parent dies (a SIGKILLed worker)."""
    with contextlib.suppress(OSError, AttributeError):
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def _serve(
    cfg_json: dict[str, Any], conn: Connection, parent_end: Connection, stop: Any, parent_pid: int
) -> None:
    """The child process: answer requests until ``close`` or the parent goes away."""
    # The fork copied the parent's end of the pipe; closing it here is what lets
    # recv() see EOF once the parent is gone.
    parent_end.close()
    # SIGINT and SIGTERM are the parent's to handle: one sent to the whole process group
    # (Ctrl-C, `kill -- -PGID`, systemd) must not end the collector before the learner has
    # stopped at its cycle boundary. The child still ends with its parent (PDEATHSIG, EOF).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _die_with_parent(parent_pid)
    collector_process()
    collector: Collector | None = None
    try:
        collector = Collector(TrainConfig(**cfg_json))
        conn.send(("ok", None))
        while True:
            try:
                op, arg = conn.recv()
            except EOFError:  # the parent died
                return
            if op == "close":
                return
            if op == "collect":
                policy, episodes, env_steps = arg
                collector.load_policy(policy)
                conn.send(("ok", collector.collect(episodes, env_steps, stop)))
            elif op == "state":
                conn.send(("ok", collector.state_dict()))
            elif op == "load_state":
                collector.load_state_dict(arg)
                conn.send(("ok", None))
    except Exception as exc:
        with contextlib.suppress(BrokenPipeError, OSError):
            summary = f"{type(exc).__name__}: {str(exc).strip()}"
            conn.send(("error", (summary, traceback.format_exc())))
    finally:
        if collector is not None:
            collector.close()


class CollectorDied(RuntimeError):
    """The collector process raised or exited; ``signal``: the signal that ended it, if one did."""

    def __init__(self, message: str, signal: int | None = None) -> None:
        super().__init__(message)
        self.signal = signal


class ProcessCollector:
    """Runs the collector in a child process (``pipeline=True``).

    The child is forked: it starts in milliseconds with the learning core
    already imported, and unlike ``spawn``/``forkserver`` it never re-imports
    the user's ``__main__`` (a script calling ``train()`` at top level would
    otherwise start training again in the child). It runs only numpy, torch
    and MuJoCo code, none of which needs a lock that the parent's other
    threads (the HTTP client's threads) could hold at fork time.
    """

    _context: Any = None

    def __init__(self, cfg: TrainConfig) -> None:
        ctx = self._get_context()
        self.stop = ctx.Event()
        self._conn, child = ctx.Pipe()
        self._proc = ctx.Process(
            target=_serve,
            args=(cfg.model_dump(mode="json"), child, self._conn, self.stop, os.getpid()),
            name="ugarl-collector",
            daemon=True,
        )
        self._proc.start()
        child.close()
        self._busy = False
        self._starting = True  # the child's "environments built" answer is still to come

    @classmethod
    def _get_context(cls) -> Any:
        if cls._context is None:
            cls._context = mp.get_context("fork")
        return cls._context

    def _call_result(self) -> Any:
        try:
            status, payload = self._conn.recv()
        except (EOFError, OSError) as exc:
            self._proc.join(timeout=1)  # its exit code is known once it is reaped
            code = self._proc.exitcode
            raise CollectorDied(
                f"the collector process exited (exit code {code})",
                signal=-code if code is not None and code < 0 else None,
            ) from exc
        if status == "error":
            summary, tb = payload
            raise CollectorDied(f"{summary} (in the collector process)\n{tb}")
        return payload

    def _started(self) -> None:
        """Wait, once, until the child has built its environments (or failed to).

        Not in ``__init__``: the child builds them while the learner builds its own task and
        networks, which in a fresh process includes torch's first optimizer (~1 s).
        """
        if self._starting:
            self._starting = False
            self._call_result()

    def _call(self, op: str, arg: Any = None) -> Any:
        self._started()
        self._conn.send((op, arg))
        return self._call_result()

    def submit(self, policy: dict[str, Any], episodes: int, env_steps: int) -> None:
        self._started()
        self._conn.send(("collect", (policy, episodes, env_steps)))
        self._busy = True

    def result(self) -> Collected:
        self._busy = False
        return self._call_result()

    def state_dict(self) -> dict[str, Any]:
        return self._call("state")

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._call("load_state", state)

    def close(self) -> None:
        try:
            self._started()
            if self._busy:
                self.stop.set()
                self._call_result()
            self._conn.send(("close", None))
        except (BrokenPipeError, OSError, CollectorDied):
            pass
        self._proc.join(timeout=10)
        if self._proc.is_alive():
            self._proc.kill()
            self._proc.join()
        self._conn.close()


def make_collector(cfg: TrainConfig) -> InlineCollector | ProcessCollector:
    return ProcessCollector(cfg) if cfg.pipeline else InlineCollector(cfg)
