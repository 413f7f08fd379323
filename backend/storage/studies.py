"""A study's results read from the database: ``worker.study.source.Source`` on a session.

The Studies page and ``ugarl study report`` compute with the same ``worker.study`` code; this
reads what the report reads over HTTP (run records, evaluation rows, last episode's training
time, grids) straight from the tables.
"""

from __future__ import annotations

import json

import numpy as np
from sqlalchemy import select
from sqlalchemy.orm import Session

from backend.db import raw_rows
from backend.models import Grid, Run
from backend.schemas.runs import run_out
from backend.storage.common import has_tag
from worker.study.source import Record, wall_time_of


class DbSource:
    def __init__(self, session: Session) -> None:
        self.session = session

    def runs(self, tag: str) -> list[Record]:
        query = select(Run).where(has_tag(self.session, tag)).order_by(Run.id)
        return [run_out(r) for r in self.session.scalars(query)]

    def evaluations(self, run_id: int) -> list[Record]:
        rows = raw_rows(
            self.session,
            "SELECT data FROM eval_metrics WHERE run_id = ? ORDER BY epoch",
            (run_id,),
        )
        return [json.loads(r[0]) for r in rows]

    def last_episode(self, run_id: int) -> Record | None:
        rows = raw_rows(
            self.session,
            "SELECT data FROM episode_metrics WHERE run_id = ? ORDER BY episode DESC LIMIT 1",
            (run_id,),
        )
        return json.loads(rows[0][0]) if rows else None

    def wall_time(self, run_id: int) -> float | None:
        return wall_time_of(self.last_episode(run_id))

    def grid_episodes(self, run_id: int) -> list[int]:
        query = select(Grid.episode).where(Grid.run_id == run_id).order_by(Grid.episode)
        return list(self.session.scalars(query))

    def grid(self, run_id: int, episode: int) -> Record | None:
        g = self.session.get(Grid, (run_id, episode))
        if g is None:
            return None
        values = np.frombuffer(g.values, dtype="<f4").reshape(g.rows, g.cols)
        return {
            "episode": g.episode,
            "shape": [g.rows, g.cols],
            "extent": g.extent,
            **g.markers,
            "values": values.astype(np.float64),
        }
