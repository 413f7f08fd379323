"""``ugarl db migrate``: brings a database to the newest schema; a bad URL names the setting."""

from __future__ import annotations

import sqlite3
import subprocess
from pathlib import Path

from tests.support.app import head_revision
from tests.support.server import REPO, ugarl_command


def _db(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ugarl_command(), "db", *args], cwd=REPO, capture_output=True, text=True, timeout=120
    )


def test_migrate_creates_the_newest_schema(tmp_path: Path) -> None:
    path = tmp_path / "sub" / "lab.db"
    out = _db("migrate", "--database-url", f"sqlite:///{path}")
    assert out.returncode == 0, out.stderr
    with sqlite3.connect(path) as conn:
        (version,) = conn.execute("SELECT version_num FROM alembic_version").fetchone()
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert version == head_revision() and {"runs", "sweeps", "episode_metrics", "grids"} <= tables
    assert _db("migrate", "--database-url", f"sqlite:///{path}").returncode == 0  # idempotent


def test_bad_urls_are_refused_with_the_setting_named(tmp_path: Path) -> None:
    out = _db("migrate", "--database-url", "mysql://u:p@h/db")
    assert out.returncode == 2, out.stderr
    assert "DATABASE_URL" in out.stderr and "postgresql+psycopg" in out.stderr
    out = _db("copy", "--from", f"sqlite:///{tmp_path / 'a.db'}", "--to", "oracle://x")
    assert out.returncode == 2 and "unsupported DATABASE_URL 'oracle://x'" in out.stderr
    out = _db("copy", "--to", f"sqlite:///{tmp_path / 'b.db'}")
    assert out.returncode == 2 and "--from" in out.stderr  # argparse: required flag
