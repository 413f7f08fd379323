"""Where a study's results are read from: the REST API (CLI, report) or the database (service).

:class:`Source` is what ``worker.study.results`` needs: the run records, each run's evaluation
rows and training time, and a grid by episode. :class:`ApiSource` reads them over HTTP with
the public endpoints; the service implements the same protocol on its own database session
(``backend/studies.py``), so the page and the report compute the same numbers.
"""

from __future__ import annotations

import base64
from typing import Any, Protocol

import httpx
import numpy as np

Record = dict[str, Any]


class Source(Protocol):
    def runs(self, tag: str) -> list[Record]:
        """Every run record (``GET /api/runs`` items) carrying ``tag``."""

    def evaluations(self, run_id: int) -> list[Record]: ...

    def wall_time(self, run_id: int) -> float | None:
        """The run's training time: its last episode's ``wall_time``."""

    def grid_episodes(self, run_id: int) -> list[int]: ...

    def grid(self, run_id: int, episode: int) -> Record | None:
        """The grid record with ``values`` as a float array [rows, cols], or None."""


def decode_values(b64: str, shape: list[int]) -> np.ndarray:
    return np.frombuffer(base64.b64decode(b64), dtype="<f4").reshape(shape).astype(np.float64)


class ApiSource:
    """Reads a study's results through the public REST API (read endpoints only)."""

    PAGE = 1000

    def __init__(self, client: httpx.Client) -> None:
        self.client = client
        self._metrics: dict[int, Record] = {}

    def _get(self, path: str, **params: Any) -> Any:
        r = self.client.get(path, params=params or None)
        r.raise_for_status()
        return r.json()

    def runs(self, tag: str) -> list[Record]:
        out: list[Record] = []
        while True:
            page = self._get("/runs", tag=tag, limit=self.PAGE, offset=len(out))
            out.extend(page["runs"])
            if not page["runs"] or len(out) >= page["total"]:
                return out

    def _metrics_of(self, run_id: int) -> Record:
        if run_id not in self._metrics:
            self._metrics[run_id] = self._get(f"/runs/{run_id}/metrics")
        return self._metrics[run_id]

    def evaluations(self, run_id: int) -> list[Record]:
        return self._metrics_of(run_id)["evaluations"]

    def wall_time(self, run_id: int) -> float | None:
        episodes = self._metrics_of(run_id)["episodes"]
        return float(episodes[-1]["wall_time"]) if episodes else None

    def grid_episodes(self, run_id: int) -> list[int]:
        return [g["episode"] for g in self._get(f"/runs/{run_id}/grids")["grids"]]

    def grid(self, run_id: int, episode: int) -> Record | None:
        r = self.client.get(f"/runs/{run_id}/grids/{episode}", params={"encoding": "b64"})
        if r.status_code == 404:
            return None
        r.raise_for_status()
        rec = r.json()
        rec["values"] = decode_values(rec.pop("values_b64"), rec["shape"])
        return rec
