"""``ugarl sweep``: submit a grid of runs to the API and optionally wait for it.

    ugarl sweep --api http://127.0.0.1:8000 --base '{"task": "reach_2d", "steps": 2000}' \\
        --grid seed=0:3 --grid dropout=0.1,0.2 --grid critic=nn,mc_dropout --wait

``--grid NAME=VALUES`` follows the contract's range syntax (``worker.contract.ranges``):
``a,b,c`` a list; ``start:stop[:step]`` an integer range with the stop excluded
(``seed=0:3`` is seeds 0, 1, 2); ``[...]`` a JSON list, for tuple fields. Values
are checked here with their field's type before anything is queued; the client
itself is ``worker.client.sweeps``.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import Any

from worker.client.sweeps import (
    SweepError,
    id_ranges,
    load_base,
    make_client,
    parse_grid,
    preview,
    submit,
    summary_table,
    sweep_runs,
    wait,
)

DESCRIPTION = "Submit a grid of runs to the ugarl API and optionally wait for it."


def _add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--api",
        default=os.environ.get("UGARL_API", "http://127.0.0.1:8000"),
        help="API root (env UGARL_API)",
    )
    p.add_argument(
        "--token", default=os.environ.get("UGARL_TOKEN"), help="bearer token (env UGARL_TOKEN)"
    )
    p.add_argument(
        "--base",
        default=None,
        metavar="JSON_OR_FILE",
        help="base config: inline JSON object or a JSON file",
    )
    p.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="NAME=VALUES",
        help="a swept field: a,b,c | start:stop[:step] (stop excluded) | JSON list; repeatable",
    )
    p.add_argument("--name", default=None, help="sweep name shown in the UI")
    p.add_argument("--tag", action="append", default=[], help="tag for every run; repeatable")
    p.add_argument(
        "--wait",
        action="store_true",
        help="show progress until every run finished, then print a summary",
    )
    p.add_argument("--interval", type=float, default=2.0, help="seconds between polls with --wait")
    p.add_argument("--preview", action="store_true", help="only print how many runs the sweep has")
    p.set_defaults(func=run_cli)


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``ugarl sweep`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "sweep",
        help="submit a grid of runs to the API (and wait for it)",
        description=DESCRIPTION,
        epilog="Value syntax: a,b,c | start:stop[:step] (integers, stop excluded) | JSON list.",
    )
    _add_arguments(p)
    return p


def run_cli(args: argparse.Namespace) -> int:
    try:
        base = load_base(args.base)
        # Checked here for an early, offline error; the server parses the same text with the
        # same parser (worker.contract.ranges), so what runs is what the server says.
        texts, values = parse_grid(args.grid)
        count = 1
        for vals in values.values():
            count *= len(vals)
        for name, vals in values.items():
            print(f"  {name}: {json.dumps(vals)}", file=sys.stderr)
        with make_client(args.api, args.token) as client:
            if args.preview:
                print(f"{preview(client, base, texts)} runs")
                return 0
            data = submit(client, base, texts, args.name, args.tag)
            sweep = data.get("sweep", {})
            runs = sweep_runs(data)
            ids = [r["id"] for r in runs]
            print(f"sweep {sweep.get('id')}: {len(runs)} runs queued (ids {id_ranges(ids)})")
            if count != len(runs):
                print(
                    f"note: expected {count} combinations, the API created {len(runs)}",
                    file=sys.stderr,
                )
            if not args.wait:
                return 0
            runs = wait(client, int(sweep["id"]), args.interval)
        print(summary_table(runs))
        return 0 if all(r["status"] == "succeeded" for r in runs) else 1
    except SweepError as exc:
        print(f"ugarl sweep: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; the sweep keeps running on the server", file=sys.stderr)
        return 130


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ugarl sweep", description=DESCRIPTION)
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
