"""Ray executor vs the local process pool: a 4-run ``reach_2d`` sweep of 3,000 steps each.

Starts one local Ray cluster with 2 CPUs (``ray.cluster_utils.Cluster``: one head node, no
dashboard, token auth off because it lives only for this benchmark and is stopped with
``cluster.shutdown()``), then, alternating the order every round, a real ``ugarl serve`` on a
fresh SQLite file per variant:

- ``local``: ``--executor local --workers 2`` (today's default on this machine),
- ``ray``: ``--executor ray`` (a run asks for 2 CPUs, pipeline=True: one run at a time),
- ``ray-1cpu``: ``--executor ray --ray-cpus-per-run 1`` (two runs at a time, like the pool).

Each variant gets the same sweep (seeds 0-3, the default config otherwise). Reported: wall time
from the sweep's POST to its last run finishing, and per-run dispatch overhead = ``started_at``
minus the later of the run's ``created_at`` and the previous run's ``finished_at`` (when its
slot became free), both from the server's own timestamps. Writes docs/benchmarks_ray.md.

    .venv/bin/python bench/bench_ray.py                  # 2 rounds, writes docs/benchmarks_ray.md
    .venv/bin/python bench/bench_ray.py --rounds 1 --steps 1000 --no-write
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parent.parent

from common import load, machine  # noqa: E402  (bench/common.py)

#: The ``ugarl`` entry point as a module (run from this source tree).
CLI = "ugarl.main"
CPUS = 2
VARIANTS: dict[str, list[str]] = {
    "local": ["--executor", "local", "--workers", str(CPUS)],
    "ray": ["--executor", "ray"],
    "ray-1cpu": ["--executor", "ray", "--ray-cpus-per-run", "1"],
}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def parse_time(value: str) -> float:
    return datetime.fromisoformat(value).timestamp()


def start_server(variant: str, folder: Path, ray_address: str | None) -> tuple[Any, str]:
    port = free_port()
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
        "DATABASE_URL": f"sqlite:///{folder / 'experiments.db'}",
        "UGARL_DATA_DIR": str(folder / "data"),
        "UGARL_TOKEN": "",
    }
    args = list(VARIANTS[variant])
    if variant.startswith("ray"):
        args += ["--ray-address", str(ray_address)]
    log = (folder / "server.log").open("wb")
    proc = subprocess.Popen(
        [sys.executable, "-m", CLI, "serve", "--port", str(port), *args],
        cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT,
    )  # fmt: skip
    log.close()
    url = f"http://127.0.0.1:{port}/api"
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"{variant}: server exited:\n{(folder / 'server.log').read_text()}")
        try:
            health = httpx.get(url + "/health", timeout=2).json()
            if health["executor"].get("kind") == "local" or health["executor"].get("connected"):
                break
        except httpx.TransportError:
            pass
        time.sleep(0.2)
    else:
        raise RuntimeError(f"{variant}: server did not come up")
    return proc, url


def stop_server(proc: Any) -> None:
    proc.terminate()
    try:
        proc.wait(60)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait(10)


def run_sweep(url: str, steps: int) -> dict[str, Any]:
    """POST the sweep, wait for it; wall time and per-run dispatch overheads."""
    with httpx.Client(base_url=url, timeout=30) as api:
        t0 = time.time()
        resp = api.post(
            "/sweeps",
            json={
                "name": "bench-ray",
                "base": {"task": "reach_2d", "steps": steps},
                "grid": {"seed": [0, 1, 2, 3]},
            },
        )
        resp.raise_for_status()
        ids = [r["id"] for r in resp.json()["runs"]]
        while True:
            runs = [api.get(f"/runs/{i}").json() for i in ids]
            if any(r["status"] in ("failed", "cancelled") for r in runs):
                raise RuntimeError(f"a run did not succeed: {runs}")
            if all(r["status"] == "succeeded" for r in runs):
                break
            time.sleep(0.2)
    wall = max(parse_time(r["finished_at"]) for r in runs) - t0
    finished = sorted(parse_time(r["finished_at"]) for r in runs)
    cold, warm = [], []
    for r in runs:
        started = parse_time(r["started_at"])
        freed = [f for f in finished if f <= started]
        overhead = started - max([parse_time(r["created_at"]), *freed])
        # First wave: nothing had finished yet (Ray starts its worker processes then).
        (warm if freed else cold).append(overhead)
    return {"wall": wall, "cold": cold, "warm": warm, "overheads": cold + warm}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int, default=2, help="rounds of every variant (alternated)")
    p.add_argument("--steps", type=int, default=3000, help="env steps per run")
    p.add_argument("--variants", default=",".join(VARIANTS), help="comma list of variants")
    p.add_argument("--no-write", action="store_true", help="print only")
    args = p.parse_args()
    variants = [v for v in args.variants.split(",") if v]

    from ray.cluster_utils import Cluster

    started = datetime.now(UTC)
    load_before = load()
    cluster = Cluster(
        initialize_head=True,
        head_node_args={
            "num_cpus": CPUS,
            "include_dashboard": False,
            "object_store_memory": 100 * 1024 * 1024,
            "node_ip_address": "127.0.0.1",  # loopback only
        },
        enable_token_auth=False,
    )
    results: dict[str, list[dict[str, Any]]] = {v: [] for v in variants}
    order_log = []
    try:
        for rnd in range(args.rounds):
            order = variants if rnd % 2 == 0 else variants[::-1]
            order_log.append(order)
            for variant in order:
                with tempfile.TemporaryDirectory(prefix=f"bench-ray-{variant}-") as tmp:
                    proc, url = start_server(variant, Path(tmp), cluster.address)
                    try:
                        time.sleep(5)  # local workers preload torch before their first claim
                        res = run_sweep(url, args.steps)
                    finally:
                        stop_server(proc)
                results[variant].append(res)
                print(
                    f"round {rnd + 1} {variant:9s} wall {res['wall']:6.1f} s  overhead first "
                    f"wave {', '.join(f'{o:.2f}' for o in res['cold'])} s, later "
                    f"{', '.join(f'{o:.2f}' for o in res['warm'])} s",
                    flush=True,
                )
    finally:
        cluster.shutdown()

    report = render(results, args, started, load_before, order_log)
    print(report)
    if not args.no_write:
        (ROOT / "docs" / "benchmarks_ray.md").write_text(report)
    return 0


def render(
    results: dict[str, list[dict[str, Any]]],
    args: argparse.Namespace,
    started: datetime,
    load_before: str,
    order_log: list[list[str]],
) -> str:
    base = (
        statistics.median(r["wall"] for r in results.get("local", []))
        if "local" in results
        else None
    )
    lines = [
        "# Ray executor benchmarks",
        "",
        f"Command: `python bench/bench_ray.py --rounds {args.rounds} --steps {args.steps}`  ",
        f"Machine: {machine()}; load average before {load_before}, after {load()}  ",
        f"Date: {started:%Y-%m-%d %H:%M} UTC  ",
        "Cluster: one local Ray node with 2 CPUs (`ray.cluster_utils.Cluster`, no dashboard).  ",
        "Order of the variants per round: " + "; ".join(", ".join(o) for o in order_log) + ".",
        "",
        f"A sweep of 4 `reach_2d` runs of {args.steps} steps (seeds 0-3, default config: "
        "pipeline=True). Wall: the sweep's POST to its last `finished_at`. Dispatch overhead "
        "per run: `started_at` minus the later of its `created_at` and the previous "
        "`finished_at` (its slot freed); first wave = runs that started before any run "
        "finished (the local workers imported torch before the sweep, Ray starts and imports "
        "in its worker processes then), later = runs that took a freed slot.",
        "",
        "| variant | median wall (s) | rounds (s) | ratio to local | overhead first wave, "
        "median (s) | overhead later runs, median (max) (s) |",
        "| --- | ---: | --- | ---: | ---: | ---: |",
    ]
    for variant, rs in results.items():
        walls = [r["wall"] for r in rs]
        cold = [o for r in rs for o in r["cold"]] or [float("nan")]
        warm = [o for r in rs for o in r["warm"]] or [float("nan")]
        med = statistics.median(walls)
        ratio = f"{med / base:.2f}x" if base else "-"
        lines.append(
            f"| {variant} | {med:.1f} | {', '.join(f'{w:.1f}' for w in walls)} | {ratio} | "
            f"{statistics.median(cold):.2f} | {statistics.median(warm):.2f} ({max(warm):.2f}) |"
        )
    lines.append("")
    return "\n".join(lines)


if __name__ == "__main__":
    raise SystemExit(main())
