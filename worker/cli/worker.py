"""``ugarl worker``: claim queued runs from the API, train them, stream the results back.

    ugarl worker --api http://127.0.0.1:8000 [--token T] [--once]
    ugarl worker --api URL --run 42            (train queued run 42 now, then exit)
    python -m worker.cli.worker --api ...      (the same, without the ``ugarl`` script)

The loop itself is :class:`worker.client.claim.Worker`; a Ray task's one run is
:func:`worker.client.task.run_one`.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path
from typing import Any

from worker.client.claim import DEFAULT_POLL, Worker, WorkerOptions
from worker.client.lease import DEFAULT_HEARTBEAT
from worker.client.reporter import DEFAULT_BATCH_SECONDS
from worker.client.task import setup_logging

DESCRIPTION = "Claim queued runs from the ugarl API, train them and stream results back."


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
        "--worker-token",
        default=os.environ.get("UGARL_WORKER_TOKEN") or None,
        help="the server's worker credential when it has one apart from the user token "
        "(env UGARL_WORKER_TOKEN; default: --token)",
    )
    p.add_argument(
        "--once",
        action="store_true",
        help="train at most one run, then exit (exit at once if none is queued)",
    )
    p.add_argument(
        "--run",
        type=int,
        default=None,
        metavar="ID",
        help="train exactly the queued run ID (ahead of the queue's order), then exit",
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
        description=DESCRIPTION,
    )
    _add_arguments(p)
    return p


def _run_from_args(args: argparse.Namespace) -> int:
    setup_logging(args.verbose)
    worker = Worker(
        WorkerOptions(
            api=args.api,
            token=args.worker_token or args.token,
            once=args.once,
            poll=args.poll,
            heartbeat=args.heartbeat,
            batch_seconds=args.batch_seconds,
            work_dir=args.work_dir,
            keep_work=args.keep_work,
        )
    )
    worker.install_signal_handlers()
    if args.run is not None:
        # Load torch and MuJoCo before holding a lease (a plain import would rebind `worker`).
        importlib.import_module("worker.core.train")
        outcome = worker.claim_run(args.run)
        return 0 if outcome == "succeeded" else 1
    return worker.serve()


def main(argv: list[str] | None = None) -> int:
    """``python -m worker.cli.worker --api URL [--token T] [--once] [--poll S]``."""
    parser = argparse.ArgumentParser(prog="ugarl worker", description=DESCRIPTION)
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
