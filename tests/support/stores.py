"""Which database a new test server or app gets: a SQLite file, or a PostgreSQL database.

The harness asks :func:`new_database_url` whenever a test does not name its
database; the ``store`` fixture (:mod:`tests.support.fixtures`) switches the
factory to a real PostgreSQL server for the PostgreSQL half of the suite.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path


def sqlite_url(tmp: Path) -> str:
    """The SQLite file ``tmp/experiments.db``."""
    return f"sqlite:///{tmp / 'experiments.db'}"


_factory: Callable[[Path], str] = sqlite_url


def new_database_url(tmp: Path) -> str:
    """A fresh, empty database for a server or app whose files live in ``tmp``."""
    return _factory(tmp)


@contextmanager
def databases_from(factory: Callable[[Path], str]) -> Iterator[None]:
    """New databases come from ``factory`` inside the block."""
    global _factory
    previous, _factory = _factory, factory
    try:
        yield
    finally:
        _factory = previous
