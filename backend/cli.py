"""The ``ugarl`` console entry point.

``serve`` lives here; ``train``, ``worker``, ``sweep`` and ``bench`` come from
``worker.*`` modules that register themselves through ``add_parser(subparsers)``
(each sets ``func`` with ``set_defaults``). Those modules import torch, so they
are imported only when their command is used (or for ``--help``), keeping
``ugarl serve`` light.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from backend import serve

#: command -> module providing ``add_parser(subparsers)``.
EXTERNAL_COMMANDS: dict[str, str] = {
    "train": "worker.train_cli",
    "worker": "worker.runner",
    "sweep": "worker.sweep_cli",
    "bench": "worker.bench_cli",
}


def _command_of(argv: Sequence[str]) -> str | None:
    """The first positional argument (the subcommand), if any."""
    for arg in argv:
        if not arg.startswith("-"):
            return arg
    return None


def build_parser(argv: Sequence[str]) -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ugarl",
        description="Uncertainty-guided active RL: training, sweeps and the dashboard.",
    )
    subparsers = parser.add_subparsers(dest="command", metavar="COMMAND")
    serve.add_parser(subparsers)
    command = _command_of(argv)
    wanted = [command] if command in EXTERNAL_COMMANDS else []
    if command is None or command not in {"serve", *EXTERNAL_COMMANDS}:
        wanted = list(EXTERNAL_COMMANDS)  # help or an unknown command: list everything
    for name in wanted:
        try:
            module = importlib.import_module(EXTERNAL_COMMANDS[name])
        except ImportError as exc:
            if command == name:
                parser.error(f"'{name}' is unavailable: {exc}")
            continue
        module.add_parser(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser(argv)
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        parser.print_help()
        return 2
    result = func(args)
    return int(result or 0)


if __name__ == "__main__":
    raise SystemExit(main())
