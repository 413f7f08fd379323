"""``ugarl serve``, settings, migrations and the CLI."""

from __future__ import annotations

import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import httpx
import psutil
import pytest
from alembic.script import ScriptDirectory

from backend.db import alembic_config
from backend.executors.local import LocalExecutor
from backend.settings import REPO_ROOT, Settings, SettingsError
from tests.support.server import REPO, LiveServer, ugarl_command


@pytest.mark.slow
@pytest.mark.single_store
def test_first_start_creates_the_database_in_wal_mode(tmp_path: Path) -> None:
    server = LiveServer(tmp_path / "fresh", db_path=tmp_path / "fresh" / "sub" / "experiments.db")
    assert not server.db_path.exists()
    server.start()
    try:
        assert server.db_path.exists()
        with sqlite3.connect(server.db_path) as conn:
            assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"
            version = conn.execute("SELECT version_num FROM alembic_version").fetchone()[0]
            assert version == ScriptDirectory.from_config(alembic_config()).get_current_head()
        assert server.data_dir.is_dir()
    finally:
        assert server.stop(signal.SIGINT) == 0  # Ctrl-C is a clean stop


def test_settings_precedence_and_parsing(tmp_path: Path) -> None:
    env = {
        "DATABASE_URL": "sqlite:////x/y.db",
        "UGARL_TOKEN": "",
        "UGARL_PORT": "9001",
        "UGARL_LEASE_SECONDS": "12.5",
        "UGARL_MAX_SWEEP_RUNS": "7",
    }
    s = Settings.load({"port": 9002, "host": None}, env=env)
    assert s.port == 9002  # flag beats env
    assert s.host == "127.0.0.1"  # None flag = not given
    assert s.token is None  # empty variable = unset
    assert (s.lease_seconds, s.max_sweep_runs) == (12.5, 7)
    assert s.sqlite_path == Path("/x/y.db")
    d = Settings.load(env={})
    assert d.database_url == f"sqlite:///{REPO_ROOT / 'experiments.db'}"
    assert d.data_dir == REPO_ROOT / "runs" / "checkpoints"
    assert (d.lease_seconds, d.max_attempts, d.max_sweep_runs) == (60, 3, 1000)
    assert d.max_checkpoint_bytes == 2048 * 2**20 and d.max_json_bytes == 8 * 2**20
    with pytest.raises(ValueError):
        Settings.load(env={"UGARL_PORT": "eighty"})


@pytest.mark.parametrize(
    ("host", "token", "ok"),
    [
        ("127.0.0.1", None, True),
        ("::1", None, True),
        ("localhost", None, True),
        ("127.0.0.5", None, True),
        ("0.0.0.0", None, False),
        ("192.168.1.4", None, False),
        ("::", None, False),
        ("example.org", None, False),
        ("0.0.0.0", "t", True),
    ],
)
def test_bind_check(host: str, token: str | None, ok: bool) -> None:
    s = Settings.load({"host": host, "token": token}, env={})
    if ok:
        s.check_bind()
    else:
        with pytest.raises(SettingsError, match="without a token"):
            s.check_bind()


@pytest.mark.slow
def test_serve_does_not_import_torch() -> None:
    code = (
        "import sys; from ugarl import main; main.build_parser().parse_args(['serve']); "
        "from backend.app import create_app; import backend.serve, backend.executors.local; "
        "print('torch' in sys.modules)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code], cwd=REPO, capture_output=True, text=True, check=True
    )
    assert out.stdout.strip() == "False"


@pytest.mark.slow
def test_cli_lists_serve() -> None:
    out = subprocess.run(
        [*ugarl_command(), "serve", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0
    for flag in ("--host", "--port", "--workers", "--token"):
        assert flag in out.stdout


@pytest.mark.slow
def test_missing_frontend_is_a_clear_error(tmp_path: Path) -> None:
    missing = tmp_path / "missing"
    server = LiveServer(tmp_path / "nofront", env={"UGARL_FRONTEND_DIR": str(missing)})
    server.start()
    try:
        page = httpx.get(server.url + "/")
        assert page.status_code == 503
        assert str(missing / "index.html") in page.text and "UGARL_FRONTEND_DIR" in page.text
        assert "not installed" in server.log()
        assert httpx.get(server.url + "/static/plotly.min.js").status_code == 200
        assert httpx.get(server.url + "/static/app.js").status_code == 404
    finally:
        server.stop()


@pytest.mark.slow
def test_serve_starts_and_stops_local_workers(tmp_path: Path) -> None:
    server = LiveServer(tmp_path / "workers", args=["--workers", "1"])
    server.start(timeout=60)
    try:
        assert "with 1 workers" in server.log()
        proc = psutil.Process(server.proc.pid)  # type: ignore[union-attr]
        deadline = time.monotonic() + 30
        while not (children := proc.children()) and time.monotonic() < deadline:
            time.sleep(0.2)
        assert len(children) == 1
        assert children[0].cmdline()[:-2] == LocalExecutor(1, server.url, None).command()[:-2]
        assert children[0].cmdline()[-2:] == ["--api", server.url]
    finally:
        code = server.stop(signal.SIGTERM, timeout=60)
    assert code == 0
    assert not children[0].is_running() or children[0].status() == psutil.STATUS_ZOMBIE


def test_bound_socket_is_tcp_so_responses_are_not_delayed() -> None:
    """asyncio only sets TCP_NODELAY on sockets whose proto is TCP; without it every
    keep-alive response waited for a delayed ACK."""
    import socket

    from backend.serve import bind

    sock = bind("127.0.0.1", 0)
    try:
        assert sock.proto == socket.IPPROTO_TCP
    finally:
        sock.close()


@pytest.mark.slow
def test_second_server_on_the_same_database_is_refused(tmp_path: Path) -> None:
    first = LiveServer(tmp_path / "one").start()
    try:
        env = {**first.env, "UGARL_DATA_DIR": str(tmp_path / "two")}
        out = subprocess.run(
            [*ugarl_command(), "serve", "--port", "0", "--workers", "0"],
            cwd=REPO, env=env, capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert out.returncode == 2
        assert "another ugarl server is already using" in out.stderr
        assert httpx.get(first.url + "/api/health").status_code == 200
    finally:
        first.stop()
    # (The lock goes with the process: test_restart_requeues_running_runs restarts on one file.)
