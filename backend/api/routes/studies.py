"""Studies: the paper's experiments as data (``studies/*.toml``), their progress and results.

``GET /studies/{name}`` computes, from the database, exactly what ``ugarl study report``
writes (``worker.study.results``): figure series with bands over seeds, heatmaps, progress,
and each claim with its statistic, interval and verdict. ``POST /studies/{name}/launch``
queues the study's missing runs, like ``ugarl study run``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter, Query, Response
from sqlalchemy.orm import Session

from backend.api.deps import CodeVersionDep, DatabaseDep, SessionDep, SettingsDep
from backend.api.heavy import HeavyReadsDep, heavy
from backend.api.openapi import errors
from backend.api.reads import LightReadsDep
from backend.api.responses import json_response
from backend.errors import Invalid, NotFound
from backend.schemas.runs import RunsOut, run_out
from backend.schemas.studies import StudyDetail, StudyList
from backend.settings import Settings
from backend.storage import runs as run_store
from backend.storage.studies import DbSource
from backend.validation import validate_config
from worker.study.load import list_studies, load_study
from worker.study.model import Study, StudyError
from worker.study.results import StudyRuns, compute, progress
from worker.study.select import QueuedRun, group_runs, parse_seeds, plan, queue_order, study_tag

router = APIRouter(tags=["studies"])


def _load(name: str, settings: SettingsDep) -> Study:
    if not name.replace("-", "").replace("_", "").isalnum():
        raise NotFound(f"study {name!r} not found")
    path = settings.studies_dir / f"{name}.toml"
    if not path.is_file():
        raise NotFound(f"study {name!r} not found")
    try:
        return load_study(path)
    except StudyError as exc:
        raise Invalid.at(["path", "name"], str(exc)) from None


#: The query parameter ``seeds``, with the cap it must respect.
SEEDS = "start:stop or a,b,c; at most max_study_seeds (GET /api/health: limits) seeds"


def _seeds(text: str | None, settings: Settings) -> list[int] | None:
    """The seeds of ``?seeds=``; 422 beyond ``max_study_seeds`` (a study's cost grows with them:
    ~70 kB of server memory per seed on the paper study, measured in docs/benchmarks_api.md)."""
    if not text:
        return None
    try:
        seeds = parse_seeds(text)
    except StudyError as exc:
        raise Invalid.at(["query", "seeds"], str(exc)) from None
    if len(seeds) > settings.max_study_seeds:
        raise Invalid.at(
            ["query", "seeds"],
            f"{len(seeds)} seeds; the limit is max_study_seeds={settings.max_study_seeds}",
        )
    return seeds


def _only(text: str | None) -> list[str] | None:
    return [s for s in (text or "").split(",") if s] or None


def _stamp(path: Path) -> tuple[str, int, int]:
    """What changes when a study file is edited (part of the cache key of the list)."""
    st = path.stat()
    return path.name, st.st_mtime_ns, st.st_size


@router.get("/studies", response_model=StudyList)
async def list_all(reads: LightReadsDep, settings: SettingsDep) -> Response:
    """Every study file with its progress (runs done / total)."""
    paths = list_studies(settings.studies_dir)
    key = ("studies", *(_stamp(p) for p in paths))

    def read(session: Session) -> dict[str, Any]:
        out: list[dict[str, Any]] = []
        for path in paths:
            try:
                study = load_study(path)
            except StudyError as exc:
                out.append({"name": path.stem, "error": str(exc)})
                continue
            runs = StudyRuns(study, DbSource(session), list(study.seeds))
            p = progress(study, runs)
            out.append(
                {
                    "name": study.name,
                    "title": study.title,
                    "figures": [f.id for f in study.figures],
                    "claims": len(study.claims()),
                    "done": p["done"],
                    "total": p["total"],
                    "eta_seconds": p["eta_seconds"],
                }
            )
        return {"studies": out}

    return await reads.answer(key, read)


@router.get("/studies/{name}", response_model=StudyDetail, responses=errors(404))
async def get_study(
    name: str,
    db: DatabaseDep,
    reads: HeavyReadsDep,
    settings: SettingsDep,
    seeds: Annotated[str | None, Query(description=SEEDS)] = None,
    only: Annotated[str | None, Query(description="Comma-separated figure ids.")] = None,
) -> Response:
    """The study's figures, progress and claims, computed from the stored runs (a heavy read)."""
    study = _load(name, settings)
    chosen = _seeds(seeds, settings)

    def work() -> dict[str, Any]:
        with db.read() as session:
            try:
                return compute(
                    study,
                    DbSource(session),
                    chosen,
                    _only(only),
                    study_file=settings.studies_dir / f"{name}.toml",
                )
            except StudyError as exc:
                raise Invalid.at(["query", "only"], str(exc)) from None

    return json_response(await heavy(reads, work))


def _batch(q: QueuedRun) -> run_store.QueueBatch:
    """One run of a launch, new or continuing ``q.continues``; its config validated (422
    naming the field, before anything is queued)."""
    cfg = validate_config({**q.sub.config, "seed": q.seed})
    if q.continues is None:
        return run_store.QueueBatch(tags=q.sub.tags, new=[(cfg, q.name)])
    return run_store.QueueBatch(tags=q.sub.tags, continues=[(q.continues, cfg)])


@router.post(
    "/studies/{name}/launch",
    status_code=201,
    response_model=RunsOut,
    responses=errors(404, 409, 413, 415),
)
def launch(
    name: str,
    session: SessionDep,
    settings: SettingsDep,
    code_version: CodeVersionDep,
    seeds: Annotated[str | None, Query(description=SEEDS)] = None,
    only: Annotated[str | None, Query(description="Comma-separated figure ids.")] = None,
    fresh: Annotated[
        bool, Query(description="Start over even where a shorter run could be continued.")
    ] = False,
) -> dict[str, Any]:
    """Queue every run the study (or ``only`` its figures) lacks; nothing twice. A seed with
    a succeeded run at a smaller budget continues it (``storage.runs.continue_run``). At most
    ``max_sweep_runs`` runs per call, as for every route that creates runs."""
    study = _load(name, settings)
    chosen = _seeds(seeds, settings)
    stored = group_runs(study, DbSource(session).runs(study_tag(study)))
    try:
        subs = plan(study, stored, _only(only), chosen, fresh=fresh)
    except StudyError as exc:
        raise Invalid.at(["query", "only"], str(exc)) from None
    count = sum(len(sub.seeds) + len(sub.continues) for sub in subs)
    if count > settings.max_sweep_runs:
        raise Invalid.at(
            ["query", "seeds"],
            f"{count} runs to queue; the limit is max_sweep_runs={settings.max_sweep_runs}",
        )
    # Run by run in the study's queue order (seed by seed within a budget), as `ugarl study run`.
    batches = [_batch(q) for q in queue_order(subs)]
    # One transaction: a refusal midway (a source that cannot be continued) queues nothing.
    created = run_store.queue_batches(
        session, batches, data_dir=settings.data_dir, code_version=code_version
    )
    return {"runs": [run_out(r) for r in created]}
