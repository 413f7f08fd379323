"""``ugarl sweep``: submit a grid of runs to the API and optionally wait for it.

    ugarl sweep --api http://127.0.0.1:8000 --base '{"task": "reach_2d", "steps": 2000}' \\
        --grid seed=0:3 --grid dropout=0.1,0.2 --grid critic=nn,mc_dropout --wait

Grid values are parsed with the type of their ``TrainConfig`` field (ints,
floats, strings, ``null``), so ``--grid seed=0.5`` or ``--grid dropuot=0.1``
fails here with the field's name before anything is queued. Combinations are
validated by the API (e.g. ``ucb_rho`` with the ``nn`` critic); its 422 detail
is printed one problem per line.

Value syntax, per ``--grid NAME=VALUES``:

- ``a,b,c``: a list (``dropout=0.1,0.2``, ``critic=nn,mc_dropout``);
- ``start:stop[:step]``: a Python-style integer range, stop excluded
  (``seed=0:3`` is seeds 0, 1, 2);
- ``[...]``: a JSON list, for tuple fields (``obstacle_pos=[[1.3,0.9,0.5],[1.2,0.9,0.5]]``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import httpx

from worker.contract import ranges
from worker.contract.statuses import FINISHED_STATUSES

DESCRIPTION = "Submit a grid of runs to the ugarl API and optionally wait for it."
TERMINAL = FINISHED_STATUSES


class SweepError(Exception):
    """A user-facing problem (bad grid, bad base, API refusal); printed without a traceback."""


# --------------------------------------------------------------------------- parsing


def _check_field(name: str) -> None:
    try:
        ranges.check_field(name)
    except ranges.RangeError as exc:
        raise SweepError(str(exc)) from None


def parse_grid_item(text: str) -> tuple[str, list[Any]]:
    """``'seed=0:3'`` -> ``('seed', [0, 1, 2])`` with ``worker.contract.ranges``."""
    try:
        name, spec = ranges.parse_grid_item(text)
        return name, ranges.parse_values(name, spec)
    except ranges.RangeError as exc:
        raise SweepError(str(exc)) from None


def parse_grid(items: list[str]) -> dict[str, list[Any]]:
    grid: dict[str, list[Any]] = {}
    for item in items:
        name, values = parse_grid_item(item)
        if name in grid:
            raise SweepError(f"{name}: given twice in --grid")
        grid[name] = values
    return grid


def load_base(text: str | None) -> dict[str, Any]:
    """``--base`` as inline JSON or a JSON file; field names are checked here."""
    if not text:
        return {}
    path = Path(text)
    source = text
    if not text.lstrip().startswith("{") and path.exists():
        source = path.read_text(encoding="utf-8")
    try:
        base = json.loads(source)
    except json.JSONDecodeError as exc:
        where = f"file {text}" if source is not text else "--base"
        raise SweepError(f"{where}: not valid JSON ({exc}); pass a JSON object or a file") from None
    if not isinstance(base, dict):
        raise SweepError("--base: expected a JSON object of TrainConfig fields")
    for name in base:
        _check_field(name)
    return base


def format_api_error(resp: httpx.Response) -> str:
    """FastAPI's 422 ``detail`` as one ``field: message`` line per problem."""
    try:
        detail = resp.json().get("detail", resp.text)
    except (ValueError, AttributeError):
        detail = resp.text
    if isinstance(detail, str):
        return detail
    lines = []
    for err in detail if isinstance(detail, list) else [detail]:
        if not isinstance(err, dict):
            lines.append(str(err))
            continue
        loc = [str(p) for p in err.get("loc", []) if p not in ("body",)]
        where = ".".join(loc) or "request"
        msg = err.get("msg", json.dumps(err))
        if "input" in err and not isinstance(err["input"], dict | list):
            msg += f" (got {err['input']!r})"
        lines.append(f"{where}: {msg}")
    return "\n".join(lines)


# --------------------------------------------------------------------------- API


def _client(api: str, token: str | None) -> httpx.Client:
    base = api.rstrip("/")
    if not base.endswith("/api"):
        base += "/api"
    headers = {"Authorization": f"Bearer {token}"} if token else {}
    return httpx.Client(base_url=base, headers=headers, timeout=30.0, trust_env=False)


def submit(
    client: httpx.Client,
    base: dict[str, Any],
    grid: dict[str, list[Any]],
    name: str | None,
    tags: list[str],
) -> dict[str, Any]:
    body = {"base": base, "grid": grid, "name": name, "tags": tags}
    try:
        resp = client.post("/sweeps", json=body)
    except httpx.TransportError as exc:
        raise SweepError(f"cannot reach the API at {client.base_url}: {exc}") from None
    if resp.status_code == 422:
        raise SweepError("the API rejected the sweep:\n" + format_api_error(resp))
    if resp.status_code == 401:
        raise SweepError("the API needs a token: pass --token or set UGARL_TOKEN")
    if resp.status_code >= 400:
        raise SweepError(f"the API answered {resp.status_code}: {format_api_error(resp)}")
    return resp.json()


def _sweep_runs(data: dict[str, Any]) -> list[dict[str, Any]]:
    runs = data.get("runs")
    if runs is None and isinstance(data.get("sweep"), dict):
        runs = data["sweep"].get("runs")
    return list(runs or [])


def _progress(runs: list[dict[str, Any]]) -> tuple[int, int]:
    """(done, total) env steps; a finished run counts as complete whatever its status."""
    total = sum(int(r.get("total_steps") or r["config"]["steps"]) for r in runs)
    done = 0
    for r in runs:
        steps = int(r.get("total_steps") or r["config"]["steps"])
        done += steps if r["status"] in TERMINAL else min(int(r.get("env_steps") or 0), steps)
    return done, total


def wait(client: httpx.Client, sweep_id: int, interval: float = 2.0) -> list[dict[str, Any]]:
    """Poll the sweep with a progress bar over its env steps until every run is finished."""
    from tqdm import tqdm

    runs: list[dict[str, Any]] = []
    bar = None
    last_postfix = ""
    delay = interval
    try:
        while True:
            try:
                resp = client.get(f"/sweeps/{sweep_id}")
                resp.raise_for_status()
            except (httpx.TransportError, httpx.HTTPStatusError) as exc:
                # The server may be restarting; keep the bar and try again.
                if bar is not None:
                    last_postfix = f"API unreachable ({type(exc).__name__}), retrying"
                    bar.set_postfix_str(last_postfix)
                time.sleep(delay)
                delay = min(delay * 2, 30.0)
                continue
            delay = interval
            runs = _sweep_runs(resp.json())
            done, total = _progress(runs)
            if bar is None:
                bar = tqdm(total=total, unit="step", unit_scale=True, desc=f"sweep {sweep_id}")
            counts: dict[str, int] = {}
            for r in runs:
                counts[r["status"]] = counts.get(r["status"], 0) + 1
            postfix = ", ".join(f"{k} {v}" for k, v in sorted(counts.items()))
            if postfix != last_postfix:
                bar.set_postfix_str(postfix, refresh=False)
                last_postfix = postfix
            bar.update(done - bar.n)
            if runs and all(r["status"] in TERMINAL for r in runs):
                return runs
            time.sleep(interval)
    finally:
        if bar is not None:
            bar.close()


def summary_table(runs: list[dict[str, Any]]) -> str:
    """One line per run: id, name, status, episodes, env steps, final test success, error."""
    rows = [("run", "name", "status", "episodes", "env_steps", "test_success", "error")]
    for r in sorted(runs, key=lambda r: r["id"]):
        ts = r.get("latest_test_success")
        err = (r.get("error") or "").strip().splitlines()
        rows.append(
            (
                str(r["id"]),
                str(r.get("name") or ""),
                r["status"],
                str(r.get("episodes", "")),
                str(r.get("env_steps", "")),
                "-" if ts is None else f"{ts:.3f}",
                (err[0][:60] if err else ""),
            )
        )
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    return "\n".join(
        "  ".join(c.ljust(w) for c, w in zip(row, widths, strict=True)).rstrip() for row in rows
    )


# --------------------------------------------------------------------------- CLI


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
        grid = parse_grid(args.grid)
        count = 1
        for values in grid.values():
            count *= len(values)
        for name, values in grid.items():
            print(f"  {name}: {json.dumps(values)}", file=sys.stderr)
        with _client(args.api, args.token) as client:
            if args.preview:
                resp = client.post("/sweeps/preview", json={"base": base, "grid": grid})
                if resp.status_code >= 400:
                    raise SweepError("the API rejected the sweep:\n" + format_api_error(resp))
                print(f"{resp.json()['count']} runs")
                return 0
            data = submit(client, base, grid, args.name, args.tag)
            sweep = data.get("sweep", {})
            runs = _sweep_runs(data)
            ids = [r["id"] for r in runs]
            print(f"sweep {sweep.get('id')}: {len(runs)} runs queued (ids {_id_ranges(ids)})")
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


def _id_ranges(ids: list[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``'1-3, 7'``."""
    if not ids:
        return "none"
    ids = sorted(ids)
    parts, start, prev = [], ids[0], ids[0]
    for i in [*ids[1:], None]:
        if i is not None and i == prev + 1:
            prev = i
            continue
        parts.append(f"{start}-{prev}" if prev != start else str(start))
        if i is not None:
            start = prev = i
    return ", ".join(parts)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="ugarl sweep", description=DESCRIPTION)
    _add_arguments(parser)
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
