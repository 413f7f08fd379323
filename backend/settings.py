"""The one settings object of the service, read from environment variables and CLI flags.

Precedence: explicit overrides (CLI flags) > environment variables > defaults.
Every knob lives here so routes, the database layer and ``ugarl serve`` agree on
one value; nothing else reads ``os.environ``.
"""

from __future__ import annotations

import ipaddress
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

from worker.study.model import STUDIES_DIR

#: The repository (or source tree) root: ``backend/`` lives directly under it.
REPO_ROOT = Path(__file__).resolve().parent.parent

MiB = 1024 * 1024

#: Environment variable for each settings field that can be set from the environment.
ENV_VARS: dict[str, str] = {
    "database_url": "DATABASE_URL",
    "token": "UGARL_TOKEN",
    "worker_token": "UGARL_WORKER_TOKEN",
    "host": "UGARL_HOST",
    "port": "UGARL_PORT",
    "workers": "UGARL_WORKERS",
    "data_dir": "UGARL_DATA_DIR",
    "frontend_dir": "UGARL_FRONTEND_DIR",
    "studies_dir": "UGARL_STUDIES_DIR",
    "lease_seconds": "UGARL_LEASE_SECONDS",
    "lease_check_seconds": "UGARL_LEASE_CHECK_SECONDS",
    "max_attempts": "UGARL_MAX_ATTEMPTS",
    "max_sweep_runs": "UGARL_MAX_SWEEP_RUNS",
    "max_json_bytes": "UGARL_MAX_JSON_BYTES",
    "max_checkpoint_bytes": "UGARL_MAX_CHECKPOINT_BYTES",
    "events_poll_seconds": "UGARL_EVENTS_POLL_SECONDS",
    "executor": "UGARL_EXECUTOR",
    "ray_address": "UGARL_RAY_ADDRESS",
    "ray_cpus_per_run": "UGARL_RAY_CPUS_PER_RUN",
    "ray_cancel_grace_seconds": "UGARL_RAY_CANCEL_GRACE_SECONDS",
    "allowed_hosts": "UGARL_ALLOWED_HOSTS",
    "heavy_reads": "UGARL_HEAVY_READS",
    "heavy_read_wait_seconds": "UGARL_HEAVY_READ_WAIT_SECONDS",
    "stall_seconds": "UGARL_STALL_SECONDS",
    "light_reads": "UGARL_LIGHT_READS",
    "light_read_queue": "UGARL_LIGHT_READ_QUEUE",
    "light_read_wait_seconds": "UGARL_LIGHT_READ_WAIT_SECONDS",
    "admitted_reads": "UGARL_ADMITTED_READS",
    "admission_queue": "UGARL_ADMISSION_QUEUE",
    "admission_wait_seconds": "UGARL_ADMISSION_WAIT_SECONDS",
    "read_cache_bytes": "UGARL_READ_CACHE_BYTES",
    "max_study_seeds": "UGARL_MAX_STUDY_SEEDS",
    "viewer_host": "UGARL_VIEWER_HOST",
}

#: Host names every server answers to (a loopback bind is reached by these).
LOOPBACK_HOSTS: frozenset[str] = frozenset({"localhost", "127.0.0.1", "::1"})
#: Bind addresses that are not a name a client can use in its Host header.
WILDCARD_HOSTS: frozenset[str] = frozenset({"0.0.0.0", "::", ""})


def is_loopback(host: str) -> bool:
    """True when a socket bound to ``host`` only accepts connections from this machine."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.removeprefix("[").removesuffix("]")).is_loopback
    except ValueError:
        return False


class SettingsError(ValueError):
    """A setting combination the service refuses to start with."""


class Settings(BaseModel):
    """Typed, validated settings of the API server."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    database_url: str = Field(
        f"sqlite:///{REPO_ROOT / 'experiments.db'}",
        description="SQLAlchemy URL: sqlite:///file.db or postgresql+psycopg://user:pw@host/db.",
    )
    token: str | None = Field(
        None, description="Bearer token required by mutating and worker calls; None = open."
    )
    worker_token: str | None = Field(
        None,
        description="Bearer token of the /api/worker calls: the user token is then refused "
        "there, and this one on every other route; None = the user token serves both.",
    )
    host: str = Field("127.0.0.1", description="Address to bind.")
    port: int = Field(8000, ge=0, le=65535, description="Port to bind (0 = any free port).")
    workers: int | None = Field(
        None, ge=0, le=256, description="Local worker subprocesses; None = os.cpu_count()."
    )
    data_dir: Path = Field(
        REPO_ROOT / "runs" / "checkpoints", description="Folder for uploaded checkpoints."
    )
    frontend_dir: Path = Field(REPO_ROOT / "frontend", description="Static UI folder.")
    # One default for the server and `ugarl study`: the study model's (worker/study/model.py).
    studies_dir: Path = Field(STUDIES_DIR, description="Study files (*.toml).")
    lease_seconds: float = Field(
        60.0, gt=0, le=86_400, description="A claimed run's lease; heartbeats extend it."
    )
    lease_check_seconds: float = Field(
        5.0, gt=0, le=3600, description="Period of the background lease-expiry check."
    )
    max_attempts: int = Field(
        3, ge=1, le=100, description="Claims per run before an expired lease fails it."
    )
    max_sweep_runs: int = Field(
        1000, ge=1, le=100_000, description="Most runs one request may create."
    )
    max_json_bytes: int = Field(8 * MiB, ge=1024, description="Largest JSON request body.")
    # A checkpoint holds the replay buffer: ~140 MB for a full 1e6-transition Fetch buffer.
    max_checkpoint_bytes: int = Field(
        2048 * MiB, ge=1024, description="Largest checkpoint upload (streamed to disk)."
    )
    events_poll_seconds: float = Field(
        0.5, gt=0, le=60, description="How often the SSE broadcaster polls for run changes."
    )
    executor: Literal["local", "ray"] = Field(
        "local",
        description="Who trains queued runs: 'local' worker subprocesses or tasks on a Ray cluster "
        "(backend/executors/).",
    )
    ray_address: str | None = Field(
        None,
        max_length=500,
        description="Ray cluster to join (e.g. 10.0.0.5:6379 or 'auto'); None = start a private "
        "single-machine Ray for this server.",
    )
    ray_cpus_per_run: float | None = Field(
        None,
        gt=0,
        le=1024,
        description="CPUs one run asks Ray for; None = what its config uses (2 with pipeline, "
        "else 1).",
    )
    ray_cancel_grace_seconds: float = Field(
        20.0,
        gt=0,
        le=3600,
        description="After a cancel, how long a run's Ray task may take to stop before it is "
        "killed (ray.cancel force).",
    )

    @field_validator("database_url")
    @classmethod
    def _known_engine(cls, url: str) -> str:
        from backend.db import dialect_of  # db imports SQLAlchemy; settings stay light

        dialect_of(url)
        return url

    allowed_hosts: tuple[str, ...] = Field(
        (),
        description="Further Host header names the server answers to (comma-separated in the "
        "environment), besides localhost, 127.0.0.1, [::1] and the bound host.",
    )
    heavy_reads: int = Field(
        4, ge=1, le=256, description="Heavy reads (metrics, CSV, full grids, compare) at once."
    )
    heavy_read_wait_seconds: float = Field(
        5.0, ge=0, le=600, description="How long a heavy read queues before a 503."
    )
    light_reads: int = Field(
        4,
        ge=1,
        le=32,
        description="Light reads (run list, a run, sweeps, grid index, one grid, studies list) "
        "read from the database at once, in their own threads; answers are cached until the "
        "next change.",
    )
    light_read_queue: int = Field(
        2000, ge=0, le=100_000, description="Light reads that may wait for one; more get 503."
    )
    light_read_wait_seconds: float = Field(
        5.0, ge=0, le=600, description="How long a light read queues before a 503."
    )
    admitted_reads: int = Field(
        64,
        ge=1,
        le=10_000,
        description="GET requests inside the app at once; more wait at the door, so that "
        "/api/health and the workers' calls (which never wait) stay prompt under any number "
        "of readers (backend/api/admission.py).",
    )
    admission_queue: int = Field(
        10_000,
        ge=0,
        le=1_000_000,
        description="GET requests that may wait at the door; more get 503.",
    )
    admission_wait_seconds: float = Field(
        10.0, gt=0, le=600, description="How long a GET waits at the door before a 503."
    )
    read_cache_bytes: int = Field(
        64 * MiB, ge=0, description="Memory for cached light-read answers (JSON bytes)."
    )
    max_study_seeds: int = Field(
        1000,
        ge=1,
        le=100_000,
        description="Most seeds one study request (GET /api/studies/{name}, launch) may name.",
    )
    viewer_host: str = Field(
        "127.0.0.1",
        max_length=255,
        description="Address the Rerun web viewer listens on (its data port stays on loopback).",
    )
    stall_seconds: float = Field(
        30.0, gt=0, le=3600, description="A streamed response whose reader stops is cut off."
    )

    @field_validator("allowed_hosts", mode="before")
    @classmethod
    def _split_hosts(cls, value: Any) -> Any:
        if isinstance(value, str):
            value = value.split(",")
        if isinstance(value, list | tuple):
            return tuple(
                h.strip().lower().removeprefix("[").removesuffix("]") for h in value if h.strip()
            )
        return value

    @classmethod
    def load(
        cls, overrides: Mapping[str, Any] | None = None, env: Mapping[str, str] | None = None
    ) -> Settings:
        """Build settings from ``env`` (default ``os.environ``) and non-None ``overrides``."""
        env = os.environ if env is None else env
        values: dict[str, Any] = {}
        for field, var in ENV_VARS.items():
            raw = env.get(var)
            # An empty variable means "unset", so `UGARL_TOKEN= ugarl serve` is open.
            if raw is not None and raw != "":
                values[field] = raw
        for key, value in (overrides or {}).items():
            if value is not None:
                values[key] = value
        return cls.model_validate(values)

    @property
    def is_loopback(self) -> bool:
        """True when ``host`` only accepts connections from this machine."""
        return is_loopback(self.host)

    def check_bind(self) -> None:
        """Refuse to expose an open (token-less) API beyond this machine."""
        if not self.is_loopback and not self.token:
            raise SettingsError(
                f"refusing to bind {self.host!r} without a token: anyone who can reach this "
                "address could start, cancel and delete runs. Set UGARL_TOKEN or pass --token, "
                "or bind 127.0.0.1."
            )

    @property
    def worker_credential(self) -> str | None:
        """The bearer the ``/api/worker`` calls need (None: open)."""
        return self.worker_token or self.token

    @property
    def host_names(self) -> frozenset[str]:
        """Host header names (lower case, no port or brackets) this server answers to."""
        bound = self.host.lower().removeprefix("[").removesuffix("]")
        extra = set() if bound in WILDCARD_HOSTS else {bound}
        return LOOPBACK_HOSTS | extra | set(self.allowed_hosts)

    @property
    def worker_count(self) -> int:
        """Local worker subprocesses ``ugarl serve`` starts."""
        if self.workers is None:
            return os.cpu_count() or 1
        return self.workers

    @property
    def sqlite_path(self) -> Path | None:
        """The database file for a ``sqlite:///`` URL, else None."""
        prefix = "sqlite:///"
        if self.database_url.startswith(prefix):
            path = self.database_url[len(prefix) :].split("?", 1)[0]
            if path and path != ":memory:":
                return Path(path)
        return None
