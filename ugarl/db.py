"""``ugarl db migrate``, ``ugarl db copy --from URL --to URL`` and ``ugarl db restore DIR``.

Flags are parsed here; the database code is the service's (``backend.db``,
``backend.dbcopy``, ``backend.restore``), imported inside the command so no other command
loads it; like ``ugarl serve`` it is a command of the entry point's package, which sits above
the service.
"""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``ugarl db``."""
    p = subparsers.add_parser(
        "db",
        help="migrate the experiment database, copy it to another one, or restore a snapshot",
        description=(
            "Bring a database to the newest schema, copy every row into another, or load a "
            "study report's data/ snapshot into an empty one."
        ),
    )
    actions = p.add_subparsers(dest="db_command", metavar="ACTION", required=True)
    migrate = actions.add_parser("migrate", help="upgrade the schema to the newest revision")
    migrate.add_argument(
        "--database-url", help="SQLAlchemy URL (default: env DATABASE_URL, else experiments.db)"
    )
    copy = actions.add_parser(
        "copy",
        help="copy every sweep, run, episode, evaluation, grid and checkpoint reference",
        description=(
            "Copy a whole experiment database into an empty one, e.g. "
            "--from sqlite:///experiments.db --to postgresql+psycopg://user:pw@host/ugarl. "
            "Checkpoint files stay in the data folder (UGARL_DATA_DIR)."
        ),
    )
    copy.add_argument("--from", dest="source", required=True, help="source database URL")
    copy.add_argument("--to", dest="target", required=True, help="target database URL (empty)")
    restore = actions.add_parser(
        "restore",
        help="load a study report's data/ snapshot into an empty database",
        description=(
            "Load the finished runs of a study snapshot (the data/ folder `ugarl study report` "
            "writes) into an empty database: records, evaluations, the grids the report read and "
            "each run's last episode; unfinished runs queued again under their ids. A server on "
            "it reports what the snapshot reports, and `ugarl study run` submits only the runs "
            "it lacks."
        ),
    )
    restore.add_argument("snapshot", help="the snapshot folder, e.g. docs/reproduction/data")
    restore.add_argument(
        "--database-url", help="SQLAlchemy URL (default: env DATABASE_URL, else experiments.db)"
    )
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import OperationalError

    from backend.settings import Settings

    try:
        if args.db_command == "migrate":
            return _migrate(Settings.load({"database_url": args.database_url}).database_url)
        if args.db_command == "restore":
            url = Settings.load({"database_url": args.database_url}).database_url
            return _restore(args.snapshot, url)
        for url in (args.source, args.target):
            Settings.load({"database_url": url})  # refuses an unsupported URL, naming it
        return _copy(args.source, args.target)
    except ValueError as exc:
        print(f"ugarl db: invalid setting: {exc}", file=sys.stderr)
    except OperationalError as exc:
        print(f"ugarl db: cannot open the database: {exc.orig}", file=sys.stderr)
    return 2


def _migrate(url: str) -> int:
    from backend.db import Database

    db = Database.open(url)
    try:
        db.migrate()
    finally:
        db.dispose()
    print(f"ugarl db: {url.split('@')[-1]} is at the newest schema revision", file=sys.stderr)
    return 0


def _copy(source: str, target: str) -> int:
    from backend.dbcopy import CopyError, copy_database

    try:
        counts = copy_database(source, target)
    except CopyError as exc:
        print(f"ugarl db copy: {exc}", file=sys.stderr)
        return 2
    summary = ", ".join(f"{n} {name}" for name, n in counts.items())
    print(f"ugarl db copy: copied {summary}", file=sys.stderr)
    return 0


def _restore(snapshot: str, url: str) -> int:
    from pathlib import Path

    from backend.restore import RestoreError, restore_snapshot

    try:
        done = restore_snapshot(Path(snapshot), url)
    except RestoreError as exc:
        print(f"ugarl db restore: {exc}", file=sys.stderr)
        return 2
    print(
        f"ugarl db restore: {done.runs} finished runs with {done.evaluations} evaluations, "
        f"{done.grids} grids and {done.episodes} last episodes",
        file=sys.stderr,
    )
    if done.requeued:
        print(
            f"ugarl db restore: queued {len(done.requeued)} unfinished runs again under their "
            f"ids ({_ids(done.requeued)}), to train from the start",
            file=sys.stderr,
        )
    for status, ids in sorted(done.left_out.items()):
        print(
            f"ugarl db restore: left out {len(ids)} {status} runs ({_ids(ids)}): "
            "`ugarl study run` submits them again",
            file=sys.stderr,
        )
    return 0


def _ids(ids: list[int]) -> str:
    return ", ".join(map(str, ids[:20])) + (f" and {len(ids) - 20} more" if len(ids) > 20 else "")
