"""The ``ugarl`` entry point: every command (train, worker, sweep, bench, serve, study, db, bnn).

Each command lives in its own module and registers itself with ``add_parser(subparsers)``
(setting ``func``): the worker's in ``worker.cli``, the server's (``serve``, ``db``) in this
package. The modules import only the contract and the HTTP client at import time; torch and
the service are loaded by the command that needs them, so ``ugarl --help`` and ``ugarl
serve`` stay light.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from ugarl import db, serve
from worker.cli import bench, bnn, study, sweep, train, worker

COMMANDS = (train, worker, sweep, bench, serve, study, db, bnn)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ugarl",
        description="Uncertainty-guided active RL: training, sweeps and the dashboard.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    for command in COMMANDS:
        command.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    return int(func(args) or 0)


if __name__ == "__main__":
    raise SystemExit(main())
