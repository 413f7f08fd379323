"""A throwaway PostgreSQL 15 cluster for the tests: Debian's server, started for real.

``initdb`` and ``pg_ctl`` from ``/usr/lib/postgresql/15/bin`` run as the ``postgres``
user (initdb refuses root) in a temp folder that user owns, with the socket folder
inside it, a free port on 127.0.0.1, password auth and ``fsync=off``. Each test server
gets its own database (``create_database``), because claims take the oldest queued
run of the whole database. When the server cannot start, the tests FAIL with the
reason: the PostgreSQL half of the suite never skips silently.
"""

from __future__ import annotations

import os
import secrets
import shutil
import subprocess
import tempfile
from itertools import count
from pathlib import Path

import pytest

from tests.support.ports import free_port

PG_BIN = Path(os.environ.get("UGARL_PG_BIN", "/usr/lib/postgresql/15/bin"))
OS_USER = "postgres"
INSTALL_HINT = "`make test` installs it (apt-get install postgresql-15)"


class PostgresCluster:
    """One ``initdb``'d cluster, started with ``pg_ctl`` and removed at ``stop``."""

    def __init__(self) -> None:
        self.root = Path(tempfile.mkdtemp(prefix="ugarl-pg-"))
        self.data = self.root / "data"
        self.sock = self.root / "sock"
        self.log = self.root / "server.log"
        self.password = secrets.token_hex(16)
        self.port = 0
        self._names = count()

    def _as_postgres(self, *cmd: str, timeout: float = 60) -> subprocess.CompletedProcess[str]:
        return subprocess.run(
            ["runuser", "-u", OS_USER, "--", *cmd],
            capture_output=True,
            text=True,
            timeout=timeout,
            cwd=self.root,
        )

    def start(self) -> PostgresCluster:
        initdb = PG_BIN / "initdb"
        if not initdb.exists():
            self.fail(f"{initdb} not found: PostgreSQL 15 is not installed; {INSTALL_HINT}")
        if shutil.which("runuser") is None:
            self.fail("runuser not found (util-linux): cannot run initdb as the postgres user")
        self.sock.mkdir()
        pwfile = self.root / "pwfile"
        pwfile.write_text(self.password + "\n")
        try:
            shutil.chown(self.root, OS_USER)
            for path in (self.sock, pwfile):
                shutil.chown(path, OS_USER)
        except (LookupError, PermissionError) as exc:
            self.fail(f"cannot hand {self.root} to the {OS_USER!r} user: {exc}")
        out = self._as_postgres(
            str(initdb), "-D", str(self.data), "-U", "postgres", "--pwfile", str(pwfile),
            "-A", "scram-sha-256", "--no-sync", "-E", "UTF8", "--locale", "C",
        )  # fmt: skip
        pwfile.unlink()
        if out.returncode != 0:
            self.fail(f"initdb failed ({out.returncode}):\n{out.stdout}\n{out.stderr}")
        for _attempt in range(3):  # a free port can be taken between the probe and the bind
            self.port = free_port()
            options = (
                f"-c port={self.port} -c listen_addresses=127.0.0.1 "
                f"-c unix_socket_directories={self.sock} -c fsync=off "
                "-c synchronous_commit=off -c full_page_writes=off -c max_connections=400"
            )
            out = self._as_postgres(
                str(PG_BIN / "pg_ctl"), "-D", str(self.data), "-l", str(self.log),
                "-o", options, "-w", "-t", "60", "start",
            )  # fmt: skip
            if out.returncode == 0:
                return self
        self.fail(f"pg_ctl start failed:\n{out.stdout}\n{out.stderr}\n{self.server_log()}")
        raise AssertionError  # unreachable: fail raises

    def server_log(self) -> str:
        try:
            return self.log.read_text(errors="replace")[-3000:]
        except OSError:
            return ""

    def fail(self, reason: str) -> None:
        self.stop()
        pytest.fail(f"PostgreSQL test server could not start: {reason}", pytrace=False)

    def url(self, database: str = "postgres") -> str:
        """SQLAlchemy URL of ``database`` on this cluster."""
        return f"postgresql+psycopg://postgres:{self.password}@127.0.0.1:{self.port}/{database}"

    def create_database(self, prefix: str = "ugarl") -> str:
        """A new empty database; returns its URL."""
        import psycopg

        name = f"{prefix}_{next(self._names)}"
        dsn = f"host=127.0.0.1 port={self.port} user=postgres password={self.password}"
        with psycopg.connect(dsn + " dbname=postgres", autocommit=True) as conn:
            conn.execute(f'CREATE DATABASE "{name}"')
        return self.url(name)

    def drop_databases(self, urls: list[str]) -> None:
        """Drop databases made by ``create_database`` (their servers have stopped)."""
        import psycopg

        dsn = f"host=127.0.0.1 port={self.port} user=postgres password={self.password}"
        with psycopg.connect(dsn + " dbname=postgres", autocommit=True) as conn:
            for url in urls:
                name = url.rsplit("/", 1)[-1]
                conn.execute(f'DROP DATABASE IF EXISTS "{name}" WITH (FORCE)')

    def stop(self) -> None:
        if self.data.exists():
            self._as_postgres(
                str(PG_BIN / "pg_ctl"), "-D", str(self.data), "-m", "immediate", "-w", "stop"
            )
        shutil.rmtree(self.root, ignore_errors=True)
