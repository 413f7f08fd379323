"""``ugarl study``: run a paper's study through the API, follow it, and write its report.

    ugarl study run paper --api http://127.0.0.1:8000 [--only fig3b,fig5b] [--seeds 0:5]
    ugarl study run paper --only fig4 --where task=push,critic=nn --seeds 0:3
    ugarl study status paper --api URL
    ugarl study report paper --api URL --out docs/reproduction/

``run`` submits, per distinct config of the selected figures, the seeds that have no run yet
(``POST /api/runs`` with the tags ``study:<name>`` and ``figure:<id>``); a second ``run``
submits nothing. After a figure's budget is raised in the study file, a seed with a succeeded
run at the smaller budget continues that run (``--fresh``: start over). ``status`` prints
runs done / total per figure and an ETA. ``report`` reads the finished runs and writes
``report.md``, PNG figures and the curves as CSV.
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path
from typing import Any

import httpx

from worker.client.http import make_client
from worker.client.studies import ApiSource, missing, submit_missing
from worker.study.load import load_study, study_path
from worker.study.model import Filter, Study, StudyError
from worker.study.select import parse_seeds, parse_where, queue_order, wanted
from worker.study.source import CsvSource, RecordingSource, SnapshotError

DESCRIPTION = (
    "Run a study (studies/<name>.toml) through the API, follow it, write its report; record its "
    "registration commit for images without git history."
)


def _only(text: str | None) -> list[str] | None:
    return [s.strip() for s in text.split(",") if s.strip()] if text else None


def _fmt_duration(seconds: float | None) -> str:
    if seconds is None:
        return "unknown (no run finished yet)"
    m, s = divmod(round(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


def _where(text: str | None) -> Filter | None:
    return parse_where(text) if text else None


def cmd_run(args: argparse.Namespace, study: Study, client: httpx.Client) -> int:
    only, seeds = _only(args.only), parse_seeds(args.seeds) if args.seeds else None
    where = _where(args.where)
    if args.dry_run:
        queued = queue_order(missing(client, study, only, seeds, where, args.fresh))
        for q in queued:
            line = f"{q.name} ({q.sub.config['steps']} steps)"
            if q.continues is None:
                print(f"would queue {line}")
            else:
                print(f"would continue #{q.continues} to {line}")
        print(f"{len(queued)} run(s) would be submitted (dry run), in this order")
        return 0
    created = submit_missing(client, study, only, seeds, where, args.fresh)
    if not created:
        print(f"study {study.name}: every run is already there; nothing submitted")
    for run in created:
        src = run.get("continued_from")
        print(f"queued #{run['id']} {run['name']}" + (f" (continues #{src})" if src else ""))
    print(f"{len(created)} run(s) submitted")
    return 0


def cmd_status(args: argparse.Namespace, study: Study, client: httpx.Client) -> int:
    from worker.study.results import StudyRuns, progress

    only, seeds = _only(args.only), parse_seeds(args.seeds) if args.seeds else None
    runs = StudyRuns(study, ApiSource(client), list(study.seeds if seeds is None else seeds))
    p = progress(study, runs, set(only) if only else None)
    c = p["counts"]
    print(
        f"study {study.name}: {p['done']}/{p['total']} runs done "
        f"({c['running']} running, {c['queued']} queued, {c['failed']} failed, "
        f"{c['cancelled']} cancelled, {p['missing']} not submitted)"
    )
    for fig, f in p["figures"].items():
        print(f"  {fig:<28} {f['done']:>4}/{f['total']}")
    print(f"ETA of the submitted runs: {_fmt_duration(p['eta_seconds'])}")
    if p["missing"] and p["missing_cpu_hours"] is not None:
        print(
            f"not submitted: {p['missing']} runs, about {p['missing_cpu_hours']:.1f} CPU-hours "
            f"({p['missing_wall_hours']:.1f} h on a machine like the study's cost reference)"
        )
    return 0


def cmd_report(args: argparse.Namespace, study: Study, client: httpx.Client) -> int:
    from worker.study.report import write_report
    from worker.study.results import compute

    seeds = parse_seeds(args.seeds) if args.seeds else None
    if args.from_data:
        source: Any = CsvSource(Path(args.from_data))
        api = None
    else:
        source = RecordingSource(ApiSource(client))
        api = args.api
    result = compute(study, source, seeds, _only(args.only), study_file=study_path(args.study))
    out = write_report(
        study,
        result,
        Path(args.out),
        api=api,
        recorded=source if isinstance(source, RecordingSource) else None,
    )
    verdicts = ", ".join(f"{c['id']}: {c['verdict']}" for c in result["claims"])
    print(f"wrote {out}\n{verdicts}")
    return 0


def cmd_record(args: argparse.Namespace, study: Study, client: httpx.Client) -> int:
    """Write studies/<name>.registration.json from git, for checkouts and images without it."""
    from worker.study.registration import write_record

    try:
        record = write_record(study, study_path(args.study))
    except ValueError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"wrote {record}")
    return 0


COMMANDS = {"run": cmd_run, "status": cmd_status, "report": cmd_report, "record": cmd_record}


def add_parser(subparsers: Any) -> argparse.ArgumentParser:
    """Register ``ugarl study`` on an ``argparse`` subparsers object."""
    p = subparsers.add_parser(
        "study", help="run a paper's study, follow it, report it", description=DESCRIPTION
    )
    p.add_argument("action", choices=sorted(COMMANDS), help="what to do")
    p.add_argument("study", help="a study name (studies/<name>.toml) or a .toml path")
    p.add_argument(
        "--api",
        default=os.environ.get("UGARL_API", "http://127.0.0.1:8000"),
        help="API root (env UGARL_API)",
    )
    p.add_argument(
        "--token", default=os.environ.get("UGARL_TOKEN"), help="bearer token (env UGARL_TOKEN)"
    )
    p.add_argument("--only", default=None, help="comma-separated figure ids (default: all)")
    p.add_argument("--seeds", default=None, help="start:stop (stop excluded) or a,b,c")
    p.add_argument(
        "--where",
        default=None,
        metavar="KEY=VALUE,...",
        help="run: only the configs with these field values, e.g. task=push,critic=nn",
    )
    p.add_argument(
        "--dry-run", action="store_true", help="run: print what would be submitted, submit nothing"
    )
    p.add_argument(
        "--fresh",
        action="store_true",
        help="run: train every missing run from scratch, even where a succeeded run at a "
        "smaller budget could be continued (the default after a budget is raised)",
    )
    p.add_argument("--out", default="docs/reproduction", help="report folder (report)")
    p.add_argument(
        "--from",
        dest="from_data",
        default=None,
        metavar="DIR",
        help="report: rebuild from a report's data/ folder instead of the API",
    )
    p.set_defaults(func=run_cli)
    return p


def run_cli(args: argparse.Namespace) -> int:
    try:
        study = load_study(args.study)
        # Bad --only / --seeds are refused before any request.
        wanted(
            study,
            _only(args.only),
            parse_seeds(args.seeds) if args.seeds else None,
            _where(args.where),
        )
        with make_client(args.api, args.token) as client:
            return COMMANDS[args.action](args, study, client)
    except (StudyError, SnapshotError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except httpx.TransportError as exc:
        print(f"error: cannot reach the API at {args.api}: {exc}", file=sys.stderr)
        return 2
    except httpx.HTTPStatusError as exc:
        print(
            f"error: the API answered {exc.response.status_code} for {exc.request.url}",
            file=sys.stderr,
        )
        return 2
