"""``ugarl serve``: the API, the dashboard and local workers (``backend.serve``).

A command of the entry point's own package (``ugarl``), not of the worker's ``worker.cli``:
it starts the service, and imports it only inside :func:`run_serve` and
:func:`settings_from_args`, so ``ugarl --help`` and the worker's commands work where
``backend`` is absent.
Settings come from flags, then the environment, then defaults
(``backend.settings.Settings``).
"""

from __future__ import annotations

import argparse
import logging
import sys
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from backend.settings import Settings


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``ugarl serve``."""
    p = subparsers.add_parser(
        "serve",
        help="run the experiment API, the dashboard and local workers",
        description="Serve the REST API and UI; start local workers that train queued runs.",
    )
    p.add_argument("--host", help="address to bind (default 127.0.0.1, env UGARL_HOST)")
    p.add_argument("--port", type=int, help="port (default 8000, env UGARL_PORT)")
    p.add_argument(
        "--workers",
        type=int,
        help="local worker processes (default: CPU count, env UGARL_WORKERS; 0 = API and UI only)",
    )
    p.add_argument(
        "--token", help="bearer token every /api call but /api/health needs (env UGARL_TOKEN)"
    )
    p.add_argument(
        "--worker-token",
        help="a separate bearer token for the worker calls (env UGARL_WORKER_TOKEN; "
        "default: --token)",
    )
    p.add_argument(
        "--allowed-hosts",
        help="comma-separated further Host names to answer to, besides localhost, 127.0.0.1, "
        "[::1] and --host (env UGARL_ALLOWED_HOSTS), e.g. the machine's name behind --host 0.0.0.0",
    )
    p.add_argument("--database-url", help="SQLAlchemy URL (env DATABASE_URL)")
    p.add_argument("--data-dir", help="checkpoint folder (env UGARL_DATA_DIR)")
    p.add_argument("--lease-seconds", type=float, help="run lease (env UGARL_LEASE_SECONDS)")
    p.add_argument(
        "--executor",
        choices=("local", "ray"),
        help="who trains queued runs: local worker processes (default) or Ray tasks on a "
        "cluster (env UGARL_EXECUTOR; needs the 'ray' extra, docs/ray.md)",
    )
    p.add_argument(
        "--ray-address",
        help="Ray cluster to join, e.g. HEAD_IP:6379 (env UGARL_RAY_ADDRESS; default: start a "
        "private Ray on this machine)",
    )
    p.add_argument(
        "--ray-cpus-per-run",
        type=float,
        help="CPUs each run asks Ray for (env UGARL_RAY_CPUS_PER_RUN; default 2 with "
        "pipeline=True, else 1)",
    )
    p.add_argument("--access-log", action="store_true", help="log every request")
    p.set_defaults(func=run_serve)
    return p


def settings_from_args(args: argparse.Namespace) -> Settings:
    """The service's settings: these flags over the environment over the defaults."""
    from backend.settings import Settings

    return Settings.load(
        {
            "host": args.host,
            "port": args.port,
            "workers": args.workers,
            "token": args.token,
            "worker_token": args.worker_token,
            "database_url": args.database_url,
            "data_dir": args.data_dir,
            "lease_seconds": args.lease_seconds,
            "executor": args.executor,
            "ray_address": args.ray_address,
            "ray_cpus_per_run": args.ray_cpus_per_run,
            "allowed_hosts": args.allowed_hosts,
        }
    )


def run_serve(args: argparse.Namespace) -> int:
    from backend.serve import serve

    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    try:
        settings = settings_from_args(args)
    except ValueError as exc:
        print(f"ugarl serve: invalid setting: {exc}", file=sys.stderr)
        return 2
    return serve(settings, access_log=args.access_log)
