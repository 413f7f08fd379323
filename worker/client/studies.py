"""The study commands' side of the API: read a study's results, submit its missing runs.

:class:`ApiSource` is ``worker.study.source.Source`` over the public read endpoints;
:func:`submit_missing` posts, run by run in ``select.queue_order``, the seeds the study lacks
(``POST /api/runs`` with the tags ``study:<name>`` and ``figure:<id>``), or continues a
seed's shorter run when the study's budget was raised (``POST /api/runs/{id}/continue``).
"""

from __future__ import annotations

from typing import Any

import httpx
import numpy as np

from worker.client.sweeps import format_api_error
from worker.contract.grids import decode_grid_values
from worker.study.model import Filter, Study, StudyError
from worker.study.select import Submission, group_runs, plan, queue_order, study_tag
from worker.study.source import Record, wall_time_of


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
        return wall_time_of(self.last_episode(run_id))

    def last_episode(self, run_id: int) -> Record | None:
        episodes = self._metrics_of(run_id)["episodes"]
        return dict(episodes[-1]) if episodes else None

    def grid_episodes(self, run_id: int) -> list[int]:
        return [g["episode"] for g in self._get(f"/runs/{run_id}/grids")["grids"]]

    def grid(self, run_id: int, episode: int) -> Record | None:
        r = self.client.get(f"/runs/{run_id}/grids/{episode}", params={"encoding": "b64"})
        if r.status_code == 404:
            return None
        r.raise_for_status()
        rec = r.json()
        rec["values"] = decode_grid_values(rec.pop("values_b64"), rec["shape"]).astype(np.float64)
        return rec


def missing(
    client: httpx.Client,
    study: Study,
    only: list[str] | None,
    seeds: list[int] | None,
    where: Filter | None = None,
    fresh: bool = False,
) -> list[Submission]:
    """What the study lacks on the server at ``client``."""
    stored = group_runs(study, ApiSource(client).runs(study_tag(study)))
    return plan(study, stored, only, seeds, where, fresh)


def _post(client: httpx.Client, path: str, body: dict[str, Any], what: str) -> Any:
    resp = client.post(path, json=body)
    if resp.status_code == 401:
        raise StudyError("the API needs a token: pass --token or set UGARL_TOKEN")
    if resp.status_code >= 400:
        raise StudyError(f"the API refused {what} ({resp.status_code}):\n{format_api_error(resp)}")
    return resp.json()


def submit_missing(
    client: httpx.Client,
    study: Study,
    only: list[str] | None,
    seeds: list[int] | None,
    where: Filter | None = None,
    fresh: bool = False,
) -> list[dict[str, Any]]:
    """Submit what the study lacks (nothing twice); returns the created run records.

    Seeds with a shorter succeeded run are continued from it (``select.plan``). Runs are
    queued one by one in ``select.queue_order`` (seed by seed within a budget), so that the
    configs a claim pairs by seed finish as pairs."""
    created = []
    for run in queue_order(missing(client, study, only, seeds, where, fresh)):
        what = f"{run.sub.config['task']}/{run.sub.config['critic']} seed {run.seed}"
        if run.continues is None:
            created.extend(_post(client, "/runs", run.body(), what)["runs"])
        else:
            path = f"/runs/{run.continues}/continue"
            created.append(_post(client, path, run.sub.continue_body(), what))
    return created
