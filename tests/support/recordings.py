"""Reading a Rerun recording back with Rerun's own dataframe reader (a local catalog server)."""

from __future__ import annotations

import os
from pathlib import Path

import rerun as rr

os.environ.setdefault("RERUN_ANALYTICS", "0")


def read(path: Path, entity: str, index: str | None = "episode") -> dict[str, list]:
    """Every row of ``entity`` on the timeline ``index`` as columns."""
    with rr.server.Server(host="127.0.0.1", datasets={"run": [str(path)]}) as server:
        dataset = server.client().get_dataset("run")
        table = dataset.filter_contents([entity]).reader(index=index).to_arrow_table()
    return {name: table.column(name).to_pylist() for name in table.column_names}


def column(rows: dict[str, list], suffix: str) -> list:
    """The column named ``suffix`` (an index) or ending in ``:suffix`` (a component)."""
    (name,) = [n for n in rows if n == suffix or n.endswith(":" + suffix)]
    return rows[name]
