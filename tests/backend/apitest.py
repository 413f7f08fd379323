"""Backend test helpers: a real ``ugarl serve`` on a real SQLite file, spoken to over HTTP.

The server is ``python -m backend.cli serve --port 0 --workers 0`` in a
subprocess, configured through environment variables (``backend.settings``);
it binds a free port and prints it. Tests that queue and claim runs get their
own server (claims take the oldest queued run of the whole database); the rest
share one per module.
"""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
TOKEN = "backend-test-token"

#: Small, valid run configs (nothing here trains: there are no workers).
TINY: dict[str, Any] = {"task": "reach_2d", "critic": "mc_dropout", "steps": 500}


class Server:
    """One ``ugarl serve`` subprocess."""

    def __init__(
        self,
        tmp: Path,
        *,
        token: str | None = None,
        env: dict[str, str] | None = None,
        db_path: Path | None = None,
        args: list[str] | None = None,
    ) -> None:
        self.tmp = tmp
        tmp.mkdir(parents=True, exist_ok=True)
        self.token = token
        self.db_path = db_path or tmp / "experiments.db"
        self.data_dir = tmp / "checkpoints"
        self.env = {
            **os.environ,
            "PYTHONPATH": str(REPO),
            "DATABASE_URL": f"sqlite:///{self.db_path}",
            "UGARL_DATA_DIR": str(self.data_dir),
            "UGARL_TOKEN": token or "",
            "UGARL_EVENTS_POLL_SECONDS": "0.2",
            **(env or {}),
        }
        self.args = args or []
        self.proc: subprocess.Popen[bytes] | None = None
        self.url = ""
        self.starts = 0

    @property
    def log_path(self) -> Path:
        return self.tmp / f"server-{self.starts}.log"

    def start(self, timeout: float = 30.0) -> Server:
        assert self.proc is None
        self.starts += 1
        with self.log_path.open("wb") as log:
            self.proc = subprocess.Popen(
                [sys.executable, "-m", "backend.cli", "serve", "--port", "0", "--workers", "0",
                 *self.args],
                cwd=REPO, env=self.env, stdout=log, stderr=subprocess.STDOUT,
            )  # fmt: skip
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                pytest.fail(f"server exited with {self.proc.returncode}:\n{self.log()}")
            m = re.search(r"serving on (http://\S+)", self.log_path.read_text(errors="replace"))
            if m:
                self.url = m.group(1)
                try:
                    if httpx.get(f"{self.url}/api/health", timeout=2).status_code == 200:
                        return self
                except httpx.TransportError:
                    pass
            time.sleep(0.1)
        self.stop()
        pytest.fail(f"server did not come up:\n{self.log()}")

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 15.0) -> int | None:
        """Signal the server and wait; returns its exit code."""
        if self.proc is None:
            return None
        self.proc.send_signal(sig)
        try:
            code = self.proc.wait(timeout)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(10)
        self.proc = None
        return code

    def log(self) -> str:
        return "\n".join(
            p.read_text(errors="replace") for p in sorted(self.tmp.glob("server-*.log"))
        )

    def client(self, auth: bool = True, **kw: Any) -> httpx.Client:
        headers = {"Authorization": f"Bearer {self.token}"} if auth and self.token else {}
        return httpx.Client(base_url=self.url + "/api", headers=headers, timeout=30, **kw)


def create_runs(api: httpx.Client, n: int = 1, **body: Any) -> list[dict[str, Any]]:
    """Queue ``n`` runs (seeds 0..n-1) of ``TINY`` updated by ``body['config']``."""
    cfg = {**TINY, **body.pop("config", {})}
    resp = api.post("/runs", json={"config": cfg, "seeds": list(range(n)), **body})
    assert resp.status_code == 201, resp.text
    return resp.json()["runs"]


def episode_row(episode: int, steps_per_episode: int = 50, **extra: Any) -> dict[str, Any]:
    """A record with the keys of ``worker.reporting``'s episode schema."""
    return {
        "episode": episode,
        "env_steps": steps_per_episode * (episode + 1),
        "success": float(episode % 2),
        "return": -50.0 + episode,
        "collisions": 0,
        "initial_pos": [1.3, 0.75, 0.42],
        "goal": [1.35, 0.8, 0.42],
        "score_mean": 0.1,
        "score_std": 0.01,
        "score_min": 0.0,
        "score_max": 0.2,
        "score_chosen": 0.2,
        "critic_loss": 0.5 / (episode + 1),
        "actor_loss": -1.0,
        "q_mean": -3.0,
        "sigma_mean": 0.2,
        "dropout_rates": None,
        "wall_time": 0.1 * episode,
        **extra,
    }


def eval_row(epoch: int, episode: int, env_steps: int, test_success: float) -> dict[str, Any]:
    return {
        "epoch": epoch,
        "episode": episode,
        "env_steps": env_steps,
        "test_success": test_success,
        "safe_success": None,
        "test_return": -20.0,
    }
