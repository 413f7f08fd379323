"""Storage-layer tests: the storage functions called directly on a real, migrated database
(a SQLite file, and a PostgreSQL database: see tests/backend/conftest.py)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from backend.db import Database
from backend.models import Run
from backend.settings import Settings
from backend.storage import runs
from tests.support.app import settings_for
from tests.support.records import TINY
from worker.contract.config import TrainConfig
from worker.contract.naming import run_name


@pytest.fixture
def settings(tmp_path: Path) -> Settings:
    return settings_for(tmp_path, lease_seconds=60, max_attempts=2)


def config(**fields: Any) -> dict[str, Any]:
    """A full validated config dump, as the API stores it."""
    return TrainConfig(**{**TINY, **fields}).model_dump(mode="json")


def queue(db: Database, n: int = 1, **fields: Any) -> list[int]:
    """Queue ``n`` runs (seeds 0..n-1); their ids, oldest first."""
    items = [(cfg := config(**fields, seed=seed), run_name(cfg)) for seed in range(n)]
    with db.write() as s:
        return [r.id for r in runs.create_runs(s, items, ["t"], "test-version")]


def load(db: Database, run_id: int) -> Run:
    with db.read() as s:
        run = s.get(Run, run_id)
        assert run is not None
        s.expunge(run)
        return run
