"""The sweep client: submit a grid of runs to the API, follow it, summarise it.

Grid values are the text a user typed (``seed=0:3``, ``dropout=0.1,0.2``). The
server expands such text (``docs/api.md``); the client checks it first with the
same parser (``worker.contract.ranges``), so a bad field or value fails here
with the field's name before anything is queued.
Combinations are validated by the API (e.g. ``ucb_rho`` with the ``nn``
critic); its 422 detail is shown one problem per line.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import httpx

from worker.client.http import error_detail, make_client
from worker.contract import ranges
from worker.contract.statuses import FINISHED_STATUSES

__all__ = [
    "SweepError",
    "format_api_error",
    "id_ranges",
    "load_base",
    "make_client",
    "parse_grid",
    "preview",
    "submit",
    "summary_table",
    "sweep_runs",
    "wait",
]


class SweepError(Exception):
    """A user-facing problem (bad grid, bad base, API refusal); printed without a traceback."""


# --------------------------------------------------------------------------- parsing


def _check_field(name: str) -> None:
    try:
        ranges.check_field(name)
    except ranges.RangeError as exc:
        raise SweepError(str(exc)) from None


def parse_grid(items: list[str]) -> tuple[dict[str, str], dict[str, list[Any]]]:
    """``--grid`` items as typed (``{'seed': '0:3'}``) and as values (``{'seed': [0, 1, 2]}``)."""
    texts: dict[str, str] = {}
    values: dict[str, list[Any]] = {}
    for item in items:
        try:
            name, spec = ranges.parse_grid_item(item)
            if name in texts:
                raise SweepError(f"{name}: given twice in --grid")
            values[name] = ranges.parse_values(name, spec)
        except ranges.RangeError as exc:
            raise SweepError(str(exc)) from None
        texts[name] = spec
    return texts, values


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
    detail = error_detail(resp)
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


def submit(
    client: httpx.Client,
    base: dict[str, Any],
    grid: dict[str, Any],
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


def preview(client: httpx.Client, base: dict[str, Any], grid: dict[str, Any]) -> int:
    """How many runs the sweep would create (``POST /sweeps/preview``)."""
    try:
        resp = client.post("/sweeps/preview", json={"base": base, "grid": grid})
    except httpx.TransportError as exc:
        raise SweepError(f"cannot reach the API at {client.base_url}: {exc}") from None
    if resp.status_code >= 400:
        raise SweepError("the API rejected the sweep:\n" + format_api_error(resp))
    return int(resp.json()["count"])


def sweep_runs(data: dict[str, Any]) -> list[dict[str, Any]]:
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
        done += (
            steps if r["status"] in FINISHED_STATUSES else min(int(r.get("env_steps") or 0), steps)
        )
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
            runs = sweep_runs(resp.json())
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
            if runs and all(r["status"] in FINISHED_STATUSES for r in runs):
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


def id_ranges(ids: list[int]) -> str:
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
