"""Overhead of streaming a run to the API (issue target: <= 3% of a run's wall time).

The same ``train()`` call (same config and seed, so bit-for-bit the same work)
is timed with ``NullReporter`` and with ``worker.client.reporter.HttpReporter`` talking
to a live API server (a ``uvicorn backend.app:create_app`` subprocess on a
temporary SQLite file), repetitions interleaved (the order rotates) so
machine noise hits both alike; medians are compared. The HTTP time includes
the final flush and the ``finish`` call, i.e. everything a worker's run pays
for reporting beyond the claim. The server runs on the same machine and so
competes for the same cores, which makes this an upper bound for a worker
whose API lives elsewhere.

Usage: ``python bench/bench_reporting.py [--reps 3] [--steps 5000] [--task reach]
[--critic mc_dropout] [--checkpoint-every 50] [--batch-seconds 1,3]``; writes
``docs/benchmarks_reporting.md``.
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
from dataclasses import dataclass
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from common import load, machine  # noqa: E402  (bench/common.py)

from worker.client.http import Connection  # noqa: E402
from worker.client.lease import DEFAULT_HEARTBEAT  # noqa: E402
from worker.client.reporter import (  # noqa: E402
    DEFAULT_BATCH_SECONDS,
    HttpReporter,
    ReporterOptions,
    ReporterStats,
)
from worker.contract.config import TrainConfig  # noqa: E402
from worker.core.reporting import NullReporter  # noqa: E402
from worker.core.train import train  # noqa: E402

WORKER = f"bench:{os.getpid()}"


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


def server_cpu(server: Server) -> float:
    """CPU seconds (user + system) the server process used so far."""
    fields = Path(f"/proc/{server.proc.pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


@dataclass
class Sample:
    wall: float  # seconds, train() (+ final flush and finish for HTTP)
    cpu: float  # CPU seconds of the learner process (all threads) and its collector child
    server_cpu: float = 0.0
    stats: ReporterStats | None = None

    @property
    def reporter_cpu(self) -> float:
        """CPU the reporter itself used: training-thread hand-overs + its two threads."""
        s = self.stats
        if s is None:
            return 0.0
        return s.enqueue_seconds + s.sender_cpu_seconds + s.heartbeat_cpu_seconds


def cpu_now() -> float:
    """CPU seconds of this process plus its waited-for children (train() joins its collector)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def run_null(cfg: TrainConfig) -> Sample:
    with tempfile.TemporaryDirectory() as tmp:
        c, t = cpu_now(), time.perf_counter()
        train(cfg, Path(tmp), NullReporter())
        return Sample(time.perf_counter() - t, cpu_now() - c)


def run_http(
    cfg: TrainConfig, server: Server, batch_seconds: float = DEFAULT_BATCH_SECONDS
) -> Sample:
    with httpx.Client(base_url=server.url + "/api", timeout=30) as api:
        resp = api.post("/runs", json={"config": cfg.model_dump(mode="json")})
        resp.raise_for_status()
        run_id = resp.json()["runs"][0]["id"]
        claim = api.post("/worker/claim", json={"worker": WORKER})
        assert claim.status_code == 200 and claim.json()["run"]["id"] == run_id, claim.text
        with tempfile.TemporaryDirectory() as tmp:
            # Heartbeat and batch size as `ugarl worker` uses them.
            rep = HttpReporter(
                Connection(server.url, lease=claim.json()["lease"]),
                run_id,
                WORKER,
                spool_dir=Path(tmp) / "spool",
                options=ReporterOptions(batch_seconds=batch_seconds),
            )
            sc = server_cpu(server)
            c, t = cpu_now(), time.perf_counter()
            rep.start()
            try:
                train(cfg, Path(tmp) / "out", rep)
                assert rep.finish("succeeded"), "finish not recorded"
                wall, cpu = time.perf_counter() - t, cpu_now() - c
            finally:
                rep.close()  # joins the threads, which records their CPU time
        run = api.get(f"/runs/{run_id}").json()
        assert run["status"] == "succeeded" and run["episodes"] == cfg.steps // 50, run
        return Sample(wall, cpu, server_cpu(server) - sc, rep.stats)


def _med(values: list[float]) -> float:
    return statistics.median(values)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reps", type=int, default=3)
    p.add_argument("--steps", type=int, default=5000)
    p.add_argument(
        "--checkpoint-every",
        type=int,
        default=TrainConfig.model_fields["checkpoint_every"].default,
        help="episodes between checkpoint uploads (default: the config's default)",
    )
    p.add_argument("--task", default="reach")
    p.add_argument("--critic", default="mc_dropout")
    p.add_argument(
        "--batch-seconds",
        default=f"{DEFAULT_BATCH_SECONDS:g}",
        help="comma-separated batch intervals to measure, e.g. 1,3 (default: the worker's)",
    )
    p.add_argument("--out", type=Path, default=ROOT / "docs" / "benchmarks_reporting.md")
    args = p.parse_args(argv)
    batches = [float(b) for b in args.batch_seconds.split(",")]

    cfg = TrainConfig(
        task=args.task,
        critic=args.critic,
        steps=args.steps,
        checkpoint_every=args.checkpoint_every,
    )
    modes = ["null", *(f"http@{b:g}s" for b in batches)]
    load_before = load()
    samples: dict[str, list[Sample]] = {m: [] for m in modes}
    with tempfile.TemporaryDirectory() as tmp:
        server = Server(Path(tmp))
        try:
            # Untimed warm-up of both paths: first-call costs (imports, MuJoCo
            # model compilation, allocator growth) would bias whichever goes first.
            warm = cfg.model_copy(update={"steps": 100})
            run_null(warm)
            run_http(warm, server)
            for rep in range(args.reps):
                # Rotate the order so no variant always runs first or last.
                order = modes[rep % len(modes) :] + modes[: rep % len(modes)]
                for mode in order:
                    if mode == "null":
                        sample = run_null(cfg)
                    else:
                        sample = run_http(cfg, server, batches[modes.index(mode) - 1])
                    samples[mode].append(sample)
                    print(
                        f"  rep {rep} {mode}: wall {sample.wall:.2f} s, cpu {sample.cpu:.2f} s, "
                        f"reporter cpu {sample.reporter_cpu:.3f} s, server cpu "
                        f"{sample.server_cpu:.2f} s (load {load()})",
                        flush=True,
                    )
        finally:
            server.close()
    write_report(args, argv, cfg, samples, load_before)
    return 0


def write_report(
    args: argparse.Namespace,
    argv: list[str] | None,
    cfg: TrainConfig,
    samples: dict[str, list[Sample]],
    load_before: str,
) -> None:
    wall = {m: _med([s.wall for s in v]) for m, v in samples.items()}
    cpu = {m: _med([s.cpu for s in v]) for m, v in samples.items()}
    base = wall["null"]
    cmd = "python bench/bench_reporting.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines = [
        "# Reporting overhead: `HttpReporter` vs `NullReporter`",
        "",
        "Generated by `bench/bench_reporting.py`; the issue's target is that streaming a run",
        "to the API adds at most 3% to its wall time compared with training alone.",
        "",
        f"- Command: `{cmd.strip()}`",
        f"- Machine: {machine()}; load average {load_before} before, {load()} after.",
        f"- Config: `task={cfg.task}`, `critic={cfg.critic}`, `steps={cfg.steps}` "
        f"({cfg.steps // 50} episodes), `checkpoint_every={cfg.checkpoint_every}`, "
        "every other field at its default; same seed, so every variant does identical work",
        "  (training saturates both cores: the learner and its forked collector process).",
        "- HTTP: a live `uvicorn backend.app:create_app` server on the same machine (SQLite file),",
        f"  heartbeat every {DEFAULT_HEARTBEAT:g} s, uploads when 50 records are queued, at a "
        "checkpoint, or after `http@Ns` seconds",
        f"  (the worker's default is {DEFAULT_BATCH_SECONDS:g} s); the time includes the final "
        "flush and `finish`.",
        f"- Repetitions: {args.reps}, interleaved with rotating order; medians compared.",
        "- CPU: the learner process (all threads) plus its collector child; the server's CPU is",
        "  listed apart (it shares the cores here; on a separate API host it would not).",
        "",
        "| variant | median wall (s) | vs null: medians | vs null: paired (per rep) "
        "| wall per run (s) | median CPU (s) | reporter CPU (s) | server CPU (s) | requests |",
        "| --- | ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: |",
    ]
    for m, v in samples.items():
        runs = ", ".join(f"{s.wall:.1f}" for s in v)
        if m == "null":
            lines.append(f"| NullReporter | {wall[m]:.2f} | | | {runs} | {cpu[m]:.1f} | | | |")
            continue
        rep_cpu = _med([s.reporter_cpu for s in v])
        srv = _med([s.server_cpu for s in v])
        reqs = _med([float(s.stats.requests + s.stats.heartbeats) for s in v if s.stats])
        # Same repetition = adjacent in time = the same load from other jobs.
        ratios = [h.wall / n.wall - 1 for h, n in zip(v, samples["null"], strict=True)]
        per_rep = ", ".join(f"{r:+.1%}" for r in ratios)
        lines.append(
            f"| HttpReporter {m[5:]} | {wall[m]:.2f} | {wall[m] / base - 1:+.1%} "
            f"| **{_med(ratios):+.1%}** ({per_rep}) | {runs} "
            f"| {cpu[m]:.1f} | {rep_cpu:.2f} ({rep_cpu / base:.2%}) | {srv:.2f} ({srv / base:.2%}) "
            f"| {reqs:.0f} |"
        )
    http = [s for m, v in samples.items() if m != "null" for s in v]
    st = http[-1].stats
    assert st is not None
    enqueue_ms = _med([s.stats.enqueue_seconds for s in http if s.stats]) * 1e3
    per_request_ms = (
        _med([s.server_cpu / (s.stats.requests + s.stats.heartbeats) for s in http if s.stats])
        * 1e3
    )
    lines += [
        "",
        "Columns: *paired* is the median over repetitions of each HTTP run's wall time over the",
        "NullReporter run of the same repetition (adjacent in time, so under the same load);",
        "*reporter CPU* is what `HttpReporter` itself used (training-thread hand-overs,",
        "median "
        f"{enqueue_ms:.1f} ms per run, plus its sender and heartbeat threads); *server CPU* is the",
        "API process during the run; both also as a share of the NullReporter median wall time.",
        "*requests* counts result uploads, checkpoint uploads, `finish` and heartbeats.",
        "",
        f"Per HTTP run: {st.records} records, {st.checkpoints} checkpoint uploads "
        f"({st.bytes_checkpoints / 1e6:.1f} MB). The training thread only copies each record",
        "and appends it to a queue; JSON encoding and HTTP run on the sender thread. The cost",
        f"that remains is per request on the API side (median {per_request_ms:.0f} ms of server "
        "CPU per request here),",
        "which competes with training when the API shares the worker's cores; fewer, larger",
        "batches reduce it.",
        "",
    ]
    args.out.write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    raise SystemExit(main())
