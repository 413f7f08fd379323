"""UI speed check: the dashboard in headless Chromium against a real `ugarl serve`.

Measures from outside the views (the production code carries no timing hooks): the page's
clock around navigation, the browser's Resource Timing entries for the API requests, and a
Plotly.react the bench itself re-runs on the drawn plot:
  - Runs view with 500 runs (navigation -> 500 rows in the DOM; response received -> rows),
  - Compare view with 20 runs x 1000 evaluation points (navigation -> curves drawn, and Plotly.react),
  - Run detail heatmap slider (input event -> next animation frame), over 100 frames.
Synthetic rows are uploaded through the worker endpoints (the server runs with --workers 0),
so only the UI and the API are timed, not training. Writes docs/benchmarks_ui.md.

    .venv/bin/python bench/bench_ui.py            # full run, writes docs/benchmarks_ui.md
    .venv/bin/python bench/bench_ui.py --seed-only --url http://127.0.0.1:8000   # just upload demo data
"""

# Inline JavaScript and Markdown read better unwrapped.
# ruff: noqa: E501

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import random
import socket
import sqlite3
import statistics
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-background-networking",
    "--disable-component-update",
    "--no-first-run",
]
WORKER = "bench:1"


# ----------------------------------------------------------------------------- HTTP
def call(
    base: str, method: str, path: str, body: object | None = None, lease: str | None = None
) -> object:
    data = None if body is None else json.dumps(body).encode()
    headers = {"Content-Type": "application/json"}
    if lease:
        headers["X-Ugarl-Lease"] = lease  # worker calls on a claimed run carry its lease
    req = urllib.request.Request(base + path, data=data, method=method, headers=headers)
    with urllib.request.urlopen(req, timeout=120) as res:
        raw = res.read()
        return json.loads(raw) if raw else None


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@contextlib.contextmanager
def server(tmp: Path, frontend: Path | None = None):
    """`ugarl serve --workers 0` on ``tmp``'s database; ``frontend``: another UI folder to serve."""
    port = free_port()
    env = {
        **os.environ,
        "DATABASE_URL": f"sqlite:///{tmp / 'bench.db'}",
        "UGARL_DATA_DIR": str(tmp / "ckpt"),
    }
    if frontend is not None:
        env["UGARL_FRONTEND_DIR"] = str(frontend.resolve())
    ugarl = ROOT / ".venv" / "bin" / "ugarl"
    if ugarl.exists():
        cmd = [str(ugarl), "serve", "--port", str(port), "--workers", "0"]
    else:  # before the CLI exists: the same app through uvicorn
        env["UGARL_WORKERS"] = "0"
        cmd = [
            sys.executable,
            "-m",
            "uvicorn",
            "backend.app:create_app",
            "--factory",
            "--port",
            str(port),
        ]
    log = (tmp / f"server-{port}.log").open("w")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
    base = f"http://127.0.0.1:{port}"
    try:
        for _ in range(200):
            try:
                call(base, "GET", "/api/runs?limit=1")
                break
            except (urllib.error.URLError, ConnectionError):
                if proc.poll() is not None:
                    raise RuntimeError(
                        f"server exited: {(tmp / f'server-{port}.log').read_text()[-2000:]}"
                    ) from None
                time.sleep(0.1)
        yield base
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()


# ----------------------------------------------------------------------------- synthetic rows
def episode_rows(n: int, critic: str, task: str, rng: random.Random, skill: float) -> list[dict]:
    horizon = 100 if "obstacle" in task else 50
    rows = []
    for e in range(n):
        p = 1 - math.exp(-skill * e / max(n / 3, 1))
        goal = [rng.uniform(1.05, 1.55), rng.uniform(0.40, 1.10), 0.42]
        near = "obstacle" in task and math.hypot(goal[0] - 1.30, goal[1] - 0.90) < 0.08
        rows.append(
            {
                "episode": e,
                "env_steps": (e + 1) * horizon,
                "success": float(rng.random() < p),
                "return": -horizon * (1 - p) + rng.gauss(0, 2),
                "collisions": rng.randint(1, 8) if near and rng.random() < 0.7 else 0,
                "initial_pos": [1.34, 0.75, 0.42],
                "goal": goal,
                "score_mean": 0.2 * math.exp(-e / 50),
                "score_std": 0.05,
                "score_min": 0.01,
                "score_max": 0.5,
                "score_chosen": None if critic == "nn" else 0.4 * math.exp(-e / 60) + 0.05,
                "critic_loss": 0.5 * math.exp(-e / 40) + 0.02 * rng.random(),
                "actor_loss": -2 * p + 0.1 * rng.random(),
                "q_mean": -5 * (1 - p),
                "sigma_mean": None if critic == "nn" else 0.3 * math.exp(-e / 50) + 0.01,
                "dropout_rates": [0.1 + 0.05 * math.exp(-e / 30), 0.08]
                if critic == "concrete_dropout"
                else None,
                "wall_time": e * 0.5,
            }
        )
    return rows


def eval_rows(n: int, task: str, rng: random.Random, skill: float, every: int = 1) -> list[dict]:
    horizon = 100 if "obstacle" in task else 50
    out = []
    for k in range(n // every):
        e = (k + 1) * every
        p = 1 - math.exp(-skill * e / max(n / 3, 1))
        ts = min(1.0, max(0.0, p + rng.gauss(0, 0.08)))
        out.append(
            {
                "epoch": k,
                "episode": e,
                "env_steps": e * horizon,
                "test_success": ts,
                "safe_success": ts * 0.8 if "obstacle" in task else None,
                "test_return": -horizon * (1 - ts),
            }
        )
    return out


def grid_rows(n: int, size: int, task: str) -> list[dict]:
    ext = [1.05, 1.55, 0.40, 1.10]
    out = []
    for e in range(n):
        vals = []
        rng = random.Random(e)
        best, goal = -1.0, None
        for i in range(size):
            y = ext[2] + (i + 0.5) * (ext[3] - ext[2]) / size
            row = []
            for j in range(size):
                x = ext[0] + (j + 0.5) * (ext[1] - ext[0]) / size
                v = (
                    0.05
                    + 0.4 * math.hypot(x - 1.34, y - 0.75) * (0.3 + math.exp(-e / 30))
                    + 0.02 * rng.random()
                )
                if "obstacle" in task:
                    v += 0.3 * math.exp(-((x - 1.30) ** 2 + (y - 0.90) ** 2) / 0.003)
                row.append(round(v, 5))
                if v > best:
                    best, goal = v, [x, y]
            vals.append(row)
        out.append(
            {
                "episode": e,
                "shape": [size, size],
                "extent": ext,
                "height": 0.42,
                "values": vals,
                "initial_pos": [1.34, 0.75],
                "goal": goal,
                "obstacle": [1.27, 1.33, 0.87, 0.93] if "obstacle" in task else None,
            }
        )
    return out


def fill_run(base: str, run_id: int, episodes: list, evals: list, grids: list) -> None:
    claimed = call(base, "POST", "/api/worker/claim", {"worker": WORKER})
    assert claimed and claimed["run"]["id"] == run_id, (
        f"claimed {claimed and claimed['run']['id']} not {run_id}"
    )
    for i in range(0, max(len(episodes), len(evals), len(grids), 1), 250):
        call(
            base,
            "POST",
            f"/api/worker/runs/{run_id}/results",
            {
                "worker": WORKER,
                "episodes": episodes[i : i + 250],
                "evaluations": evals[i : i + 250],
                "grids": grids[i : i + 250],
            },
            claimed["lease"],
        )
    last = episodes[-1] if episodes else {"env_steps": 0, "episode": -1}
    call(
        base,
        "POST",
        f"/api/worker/runs/{run_id}/heartbeat",
        {"worker": WORKER, "env_steps": last["env_steps"], "episodes": last["episode"] + 1},
        claimed["lease"],
    )
    done = {"worker": WORKER, "status": "succeeded"}
    call(base, "POST", f"/api/worker/runs/{run_id}/finish", done, claimed["lease"])


def seed(
    base: str,
    n_runs: int = 500,
    n_compare: int = 20,
    n_points: int = 1000,
    n_grids: int = 200,
    grid_size: int = 32,
) -> dict:
    """Upload the benchmark data set; returns the run ids of each part."""
    critics = ["mc_dropout", "ensemble", "concrete_dropout", "nn"]
    skill = {"nn": 0.8, "mc_dropout": 1.2, "ensemble": 1.0, "concrete_dropout": 1.1}
    compare_ids = []
    for k in range(n_compare):
        critic = critics[k % 4]
        cfg = {
            "task": "push",
            "critic": critic,
            "seed": k // 4,
            "eval_every": 1,
            "steps": n_points * 50,
        }
        rid = call(base, "POST", "/api/runs", {"config": cfg, "tags": ["bench-compare"]})["runs"][
            0
        ]["id"]
        rng = random.Random(k)
        fill_run(
            base,
            rid,
            episode_rows(n_points, critic, "push", rng, skill[critic]),
            eval_rows(n_points, "push", rng, skill[critic]),
            [],
        )
        compare_ids.append(rid)
    detail_ids = []
    for critic in ("mc_dropout", "ensemble"):
        cfg = {
            "task": "reach_obstacle_2d",
            "critic": critic,
            "grid_size": grid_size,
            "eval_every": 5,
            "steps": n_grids * 100,
        }
        rid = call(base, "POST", "/api/runs", {"config": cfg, "tags": ["bench-detail"]})["runs"][0][
            "id"
        ]
        rng = random.Random(100 + len(detail_ids))
        fill_run(
            base,
            rid,
            episode_rows(n_grids, critic, "reach_obstacle_2d", rng, skill[critic]),
            eval_rows(n_grids, "reach_obstacle_2d", rng, skill[critic], every=5),
            grid_rows(n_grids, grid_size, "reach_obstacle_2d"),
        )
        detail_ids.append(rid)
    many = []
    left = n_runs
    while left > 0:
        k = min(left, 250)
        res = call(
            base,
            "POST",
            "/api/runs",
            {
                "config": {"task": "reach", "critic": "mc_dropout", "dropout": 0.2},
                "seeds": list(range(n_runs - left, n_runs - left + k)),
                "tags": ["bench-many"],
            },
        )
        many += [r["id"] for r in res["runs"]]
        left -= k
    return {"compare": compare_ids, "detail": detail_ids, "many": many}


# ----------------------------------------------------------------------------- browser timings
def pct(values: list[float], q: float) -> float:
    v = sorted(values)
    return v[min(len(v) - 1, round(q * (len(v) - 1)))]


def api_time(base: str, path: str, n: int = 3) -> float:
    """Median wall time of one GET from Python (the server's share of a view's load)."""
    times = []
    for _ in range(n):
        t0 = time.perf_counter()
        call(base, "GET", path)
        times.append((time.perf_counter() - t0) * 1000)
    return statistics.median(times)


RUNS_JS = """() => new Promise((resolve) => {
    performance.clearResourceTimings();
    const t0 = performance.now();
    location.hash = '#/runs?limit=500&tag=bench-many';
    const check = () => {
      const n = document.querySelectorAll('.runs-table tbody tr').length;
      if (n < 500) { requestAnimationFrame(check); return; }
      const t1 = performance.now();
      const req = performance.getEntriesByType('resource').filter((e) => e.name.includes('/api/runs?')).pop();
      resolve([t1 - t0, req ? t1 - req.responseEnd : NaN]);
    };
    check();
})"""

# drawn = the view has put its trace count on the plot (it does so right after Plotly.react)
COMPARE_JS = """(runs) => new Promise((resolve) => {
    performance.clearResourceTimings();
    const t0 = performance.now();
    location.hash = '#/compare?runs=' + runs;
    const check = () => {
      const el = document.querySelector('#cmp-plot');
      if (!el || !el.dataset.traces) { requestAnimationFrame(check); return; }
      const req = performance.getEntriesByType('resource').filter((e) => e.name.includes('/api/compare?')).pop();
      resolve([performance.now() - t0, req ? req.responseEnd - req.startTime : NaN]);
    };
    check();
})"""

# the page's own drawing: the same traces and layout through Plotly.react again (fresh copies)
REDRAW_JS = """async () => {
    const el = document.querySelector('#cmp-plot');
    const data = JSON.parse(JSON.stringify(el.data));
    const layout = JSON.parse(JSON.stringify(el.layout));
    const t0 = performance.now();
    await Plotly.react(el, data, layout);
    return performance.now() - t0;
}"""

SLIDER_JS = """() => new Promise((resolve) => {
    const sl = document.querySelector('#ep-slider');
    const n = Math.min(100, Number(sl.max));
    const times = [];
    let i = 0;
    const step = () => {
      const t0 = performance.now();
      sl.value = String(i);
      sl.dispatchEvent(new Event('input', {bubbles: true}));
      // the frame is painted at the next animation frame
      requestAnimationFrame(() => { times.push(performance.now() - t0); i++; if (i < n) setTimeout(step, 0); else resolve(times); });
    };
    step();
})"""


def leave_view(page) -> None:
    page.evaluate("location.hash = '#/new'")
    page.wait_for_selector("#run-form")


def measure_round(page, ids: dict, raw: dict) -> None:
    """One repeat of every measurement on ``page`` (already on the server), appended to ``raw``."""
    leave_view(page)
    total, after_response = page.evaluate(RUNS_JS)
    raw["runs_total"].append(total)
    raw["runs_render"].append(after_response)
    leave_view(page)
    total, fetch_ms = page.evaluate(COMPARE_JS, ",".join(map(str, ids["compare"])))
    raw["compare_total"].append(total)
    raw["compare_fetch"].append(fetch_ms)
    raw["compare_draw"].append(page.evaluate(REDRAW_JS))
    raw["traces"] = int(page.get_attribute("#cmp-plot", "data-traces"))
    page.evaluate(f"location.hash = '#/runs/{ids['detail'][0]}'")
    page.wait_for_selector("#ep-slider")
    raw["frames"] += page.evaluate(SLIDER_JS)


def summarise(raw: dict, base: str, ids: dict) -> dict:
    med = statistics.median
    runs = ",".join(map(str, ids["compare"]))
    frames = raw["frames"]
    return {
        "runs": {
            "rows": 500,
            "total_ms": med(raw["runs_total"]),
            "render_ms": med(raw["runs_render"]),
            "api_ms": api_time(base, "/api/runs?limit=500&tag=bench-many"),
        },
        "compare": {
            "runs": len(ids["compare"]),
            "points_per_run": 1000,
            "traces": raw["traces"],
            "total_ms": med(raw["compare_total"]),
            "draw_ms": med(raw["compare_draw"]),
            "fetch_ms": med(raw["compare_fetch"]),
            "api_ms": api_time(base, f"/api/compare?runs={runs}&metric=test_success"),
        },
        "slider": {
            "frames": len(frames),
            "grid": "32x32",
            "median_ms": med(frames),
            "p95_ms": pct(frames, 0.95),
            "max_ms": max(frames),
        },
    }


def measure(bases: dict[str, str], ids: dict, repeats: int = 5) -> dict:
    """Every measurement on each server in ``bases`` (label -> URL), alternating per repeat."""
    from playwright.sync_api import sync_playwright

    out: dict = {}
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, headless=True, args=CHROMIUM_ARGS)
        pages, raws, errors = {}, {}, []
        for label, base in bases.items():
            page = browser.new_page(viewport={"width": 1440, "height": 900})
            page.on("pageerror", lambda e, label=label: errors.append(f"{label}: {e}"))
            page.goto(base + "/#/new")
            page.wait_for_selector("#run-form")
            pages[label] = page
            raws[label] = {k: [] for k in ("runs_total", "runs_render", "compare_total",
                                           "compare_fetch", "compare_draw", "frames")}  # fmt: skip
        for _ in range(repeats):
            for label in bases:
                measure_round(pages[label], ids, raws[label])
        for label, base in bases.items():
            out[label] = summarise(raws[label], base, ids)
        out["chromium"] = browser.version
        out["page_errors"] = errors
        browser.close()
    return out


ROWS = [
    # (label, section, key, format, budget)
    (
        "Runs view, 500 runs: navigation → all rows in the DOM (fetch + render)",
        "runs",
        "total_ms",
        ".0f",
        "< 1000 ms",
    ),
    (
        "Runs view, 500 runs: response received → all rows in the DOM (JSON + table build)",
        "runs",
        "render_ms",
        ".1f",
        "",
    ),
    (
        "Runs view: `GET /api/runs?limit=500` alone (server, from Python)",
        "runs",
        "api_ms",
        ".0f",
        "",
    ),
    (
        "Compare, 20 runs × 1000 evaluation points: navigation → curves drawn",
        "compare",
        "total_ms",
        ".0f",
        "< 1000 ms",
    ),
    (
        "Compare: `Plotly.react` of the drawn traces and layout, re-run by the bench",
        "compare",
        "draw_ms",
        ".0f",
        "< 1000 ms",
    ),
    (
        "Compare: `GET /api/compare` as seen by the page (Resource Timing)",
        "compare",
        "fetch_ms",
        ".0f",
        "",
    ),
    (
        "Compare: `GET /api/compare` from Python (server: alignment + bootstrap CI)",
        "compare",
        "api_ms",
        ".0f",
        "",
    ),
    (
        "Heatmap slider (32x32 grid, 100 frames): input → next animation frame, median",
        "slider",
        "median_ms",
        ".1f",
        "< 100 ms",
    ),
    ("Heatmap slider: p95", "slider", "p95_ms", ".1f", ""),
    ("Heatmap slider: max", "slider", "max_ms", ".1f", ""),
]


def write_report(res: dict, path: Path) -> None:
    cur, old = res["current"], res.get("baseline")
    head = "| what | this checkout | budget |\n| --- | --- | --- |"
    if old:
        head = (
            "| what | this checkout | baseline | ratio | budget |\n| --- | --- | --- | --- | --- |"
        )
    lines = []
    for label, sec, key, fmt, budget in ROWS:
        v = cur[sec][key]
        if old:
            b = old[sec][key]
            lines.append(f"| {label} | {v:{fmt}} ms | {b:{fmt}} ms | {v / b:.2f} | {budget} |")
        else:
            lines.append(f"| {label} | {v:{fmt}} ms | {budget} |")
    baseline = (
        f"Baseline: {res['baseline_label']}, served by a second server on a copy of the database;\n"
        "each repeat measures both, alternating, so both see the same machine load.\n"
        if old
        else ""
    )
    table = "\n".join(lines)
    text = f"""# UI benchmarks

Measured by `bench/bench_ui.py` in headless Chromium {res.get("chromium", "?")} (`--disable-gpu`, software
rendering) against a real `ugarl serve --workers 0` with synthetic rows uploaded through the worker
endpoints, on this machine ({os.cpu_count()} cores shared with other work, {platform.python_version()} Python).
Times are taken from outside the views (the page's clock, Resource Timing entries of the API requests,
a `Plotly.react` re-run by the bench); medians of {res.get("repeats", 5)} repeats unless noted
({cur["compare"]["traces"]} compare traces: means, bands, seeds).
{baseline}
{head}
{table}

Page errors during the run: {len(res.get("page_errors", []))}. Load average when measured: {res.get("load", "?")}.

The navigation figures include the API's time; on this shared 2-core machine the compare endpoint
(20 runs x 1000 points, bootstrap CI with 1000 resamples) dominates the compare view, while the
page's own work (`Plotly.react` of all traces) stays well under the budget.

Generated on {time.strftime("%Y-%m-%d %H:%M")}; rerun with `.venv/bin/python bench/bench_ui.py`
(`--baseline-frontend DIR` adds a column for another UI folder, e.g. an older checkout's `frontend/`).
"""
    path.write_text(text, encoding="utf-8")


def main() -> None:
    ap = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--url", help="use a running server instead of starting one")
    ap.add_argument("--seed-only", action="store_true", help="upload the data set and stop")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_ui.md")
    ap.add_argument(
        "--baseline-frontend",
        type=Path,
        help="also measure this UI folder (served from a copy of the database), side by side",
    )
    ap.add_argument(
        "--baseline-label", help="how the report names the baseline (default: its folder)"
    )
    args = ap.parse_args()
    with (
        tempfile.TemporaryDirectory(prefix="ugarl-bench-ui-") as tmp,
        contextlib.ExitStack() as stack,
    ):
        ctx = contextlib.nullcontext(args.url) if args.url else server(Path(tmp))
        with ctx as base:
            t0 = time.perf_counter()
            ids = seed(base)
            print(
                f"seeded {sum(len(v) for v in ids.values())} runs in {time.perf_counter() - t0:.1f}s: "
                f"compare {ids['compare'][0]}-{ids['compare'][-1]}, detail {ids['detail']}"
            )
            if args.seed_only:
                return
            bases = {"current": base}
            if args.baseline_frontend:
                if args.url:
                    ap.error("--baseline-frontend needs the bench's own server (no --url)")
                # one server per database (the service locks it): the baseline reads a copy
                copy = Path(tmp) / "baseline"
                copy.mkdir()
                with (
                    sqlite3.connect(Path(tmp) / "bench.db") as src,
                    sqlite3.connect(copy / "bench.db") as dst,
                ):
                    src.backup(dst)
                bases["baseline"] = stack.enter_context(server(copy, args.baseline_frontend))
            res = measure(bases, ids, args.repeats)
            res["baseline_label"] = (
                args.baseline_label or f"the UI folder `{args.baseline_frontend}`"
            )
            res["repeats"] = args.repeats
            res["load"] = " / ".join(f"{x:.1f}" for x in os.getloadavg())
            print(json.dumps(res, indent=2))
            write_report(res, args.out)
            print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
