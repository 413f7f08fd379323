"""``ugarl db migrate`` and ``ugarl db copy --from URL --to URL``.

Flags are parsed here; the database code is the service's (``backend.db``,
``backend.dbcopy``), imported inside the command so no other command loads it; like
``ugarl serve`` it is a command of the entry point's package, which sits above the service.
"""

from __future__ import annotations

import argparse
import sys


def add_parser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Register ``ugarl db``."""
    p = subparsers.add_parser(
        "db",
        help="migrate the experiment database or copy it to another one",
        description="Bring a database to the newest schema, or copy every row into another.",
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
    p.set_defaults(func=main)


def main(args: argparse.Namespace) -> int:
    from sqlalchemy.exc import OperationalError

    from backend.settings import Settings

    try:
        if args.db_command == "migrate":
            return _migrate(Settings.load({"database_url": args.database_url}).database_url)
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
