"""Overhead of streaming a run to the API (issue target: <= 3% of a run's wall time).

The same ``train()`` call (same config and seed, so bit-for-bit the same work)
is timed with ``NullReporter`` and with ``worker.runner.HttpReporter`` talking
to a live API server (a ``uvicorn backend.app:create_app`` subprocess on a
temporary SQLite file), repetitions interleaved (the order alternates) so
machine noise hits both alike; medians are compared. The HTTP time includes
the final flush and the ``finish`` call, i.e. everything a worker's run pays
for reporting beyond the claim. The server runs on the same machine and so
competes for the same cores, which makes this an upper bound for a worker
whose API lives elsewhere.

Usage: ``python bench/bench_reporting.py [--reps 3] [--steps 2000] [--task reach]
[--critic mc_dropout]``; writes ``docs/benchmarks_reporting.md``.
"""

from __future__ import annotations

import argparse
import os
import platform
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import httpx
import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from worker.config import TrainConfig  # noqa: E402
from worker.reporting import NullReporter  # noqa: E402
from worker.runner import HttpReporter, ReporterStats  # noqa: E402
from worker.train import train  # noqa: E402

WORKER = f"bench:{os.getpid()}"


def machine() -> str:
    cpu = "unknown CPU"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return (
        f"{os.cpu_count()} cores ({cpu}), Python {platform.python_version()}, "
        f"torch {torch.__version__}, {platform.system()} {platform.release()}"
    )


def load() -> str:
    try:
        return " ".join(Path("/proc/loadavg").read_text().split()[:3])
    except OSError:
        return "?"


class Server:
    """The API on a free port and a temporary database, stopped on exit."""

    def __init__(self, tmp: Path) -> None:
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = s.getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        env = {
            **os.environ,
            "DATABASE_URL": f"sqlite:///{tmp / 'bench.db'}",
            "UGARL_DATA_DIR": str(tmp / "data"),
            "UGARL_TOKEN": "",
        }
        self.log = (tmp / "server.log").open("wb")
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "uvicorn", "--factory", "backend.app:create_app",
             "--host", "127.0.0.1", "--port", str(self.port), "--log-level", "warning"],
            cwd=ROOT, env=env, stdout=self.log, stderr=subprocess.STDOUT,
        )  # fmt: skip
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline:
            try:
                if httpx.get(f"{self.url}/api/schema", timeout=2).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited: {(tmp / 'server.log').read_text()}")
            time.sleep(0.2)
        raise RuntimeError("server did not come up")

    def close(self) -> None:
        self.proc.terminate()
        self.proc.wait(15)
        self.log.close()


def run_null(cfg: TrainConfig) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        train(cfg, Path(tmp), NullReporter())
        return time.perf_counter() - t


def run_http(cfg: TrainConfig, server: Server) -> tuple[float, ReporterStats, dict[str, Any]]:
    with httpx.Client(base_url=server.url + "/api", timeout=30) as api:
        resp = api.post("/runs", json={"config": cfg.model_dump(mode="json")})
        resp.raise_for_status()
        run_id = resp.json()["runs"][0]["id"]
        claim = api.post("/worker/claim", json={"worker": WORKER})
        assert claim.status_code == 200 and claim.json()["run"]["id"] == run_id, claim.text
        with tempfile.TemporaryDirectory() as tmp:
            # Default batching and heartbeat, exactly as `ugarl worker` uses them.
            rep = HttpReporter(server.url, run_id, WORKER, spool_dir=Path(tmp) / "spool")
            rep.start()
            try:
                t = time.perf_counter()
                train(cfg, Path(tmp) / "out", rep)
                assert rep.finish("succeeded"), "finish not recorded"
                wall = time.perf_counter() - t
            finally:
                rep.close()
        run = api.get(f"/runs/{run_id}").json()
        assert run["status"] == "succeeded" and run["episodes"] == cfg.steps // 50, run
        return wall, rep.stats, run


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--task", default="reach")
    p.add_argument("--critic", default="mc_dropout")
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_reporting.md")
    args = p.parse_args(argv)

    # Checkpoints and grids as often as the defaults allow for a short run, so
    # the uploads being measured include them.
    cfg = TrainConfig(task=args.task, critic=args.critic, steps=args.steps, checkpoint_every=10)
    load_before = load()
    times: dict[str, list[float]] = {"null": [], "http": []}
    stats: list[ReporterStats] = []
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp))
        try:
            # Untimed warm-up of both paths: first-call costs (imports, MuJoCo
            # model compilation, allocator growth) would bias whichever goes first.
            warm = cfg.model_copy(update={"steps": 100})
            run_null(warm)
            run_http(warm, server)
            for rep in range(args.reps):
                order = ("null", "http") if rep % 2 == 0 else ("http", "null")
                for mode in order:
                    if mode == "null":
                        wall = run_null(cfg)
                    else:
                        wall, st, _ = run_http(cfg, server)
                        stats.append(st)
                    times[mode].append(wall)
                    print(f"  rep {rep} {mode}: {wall:.2f} s (load {load()})", flush=True)
        finally:
            server.close()
    med = {m: statistics.median(v) for m, v in times.items()}
    overhead = med["http"] / med["null"] - 1
    st = stats[-1]
    records = st.records
    enqueue_ms = statistics.median(s.enqueue_seconds for s in stats) * 1e3
    cmd = "python bench/bench_reporting.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Reporting overhead: `HttpReporter` vs `NullReporter`",
        "",
        "Generated by `bench/bench_reporting.py`; the issue's target is that streaming a run",
        "to the API adds at most 3% to its wall time.",
        "",
        f"- Command: `{cmd.strip()}`",
        f"- Machine: {machine()}; load average {load_before} before, {load()} after",
        "  (the machine is shared, so other processes add noise to both columns).",
        f"- Config: `task={cfg.task}`, `critic={cfg.critic}`, `steps={cfg.steps}` "
        f"({cfg.steps // 50} episodes), `checkpoint_every={cfg.checkpoint_every}`, "
        "every other field at its default; same seed, so both variants do identical work.",
        "- HTTP: a live `uvicorn backend.app:create_app` server on the same machine (SQLite file),",
        "  default batching (1 s or 50 records) and heartbeat (10 s); the time includes the final",
        "  flush and `finish`.",
        f"- Repetitions: {args.reps}, interleaved with alternating order; medians compared.",
        "",
        "| reporter | median wall (s) | runs (s) |",
        "| --- | ---: | --- |",
    ]
    for m, label in (("null", "NullReporter"), ("http", "HttpReporter")):
        lines.append(f"| {label} | {med[m]:.2f} | {', '.join(f'{t:.2f}' for t in times[m])} |")
    lines += [
        "",
        f"**Overhead: {overhead:+.1%}** of the median wall time "
        f"({med['http'] - med['null']:+.2f} s per run; target <= +3%).",
        "",
        f"Per HTTP run: {records} records; {st.requests} requests (results, checkpoints, finish) "
        f"plus {st.heartbeats} heartbeats, {st.checkpoints} checkpoint uploads "
        f"({st.bytes_checkpoints / 1e6:.1f} MB); the training thread spent {enqueue_ms:.1f} ms "
        "in total inside the reporter (record copies and queue appends; JSON and HTTP run on "
        "the sender thread).",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
