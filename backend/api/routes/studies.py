"""Studies: the paper's experiments as data (``studies/*.toml``), their progress and results.

``GET /studies/{name}`` computes, from the database, exactly what ``ugarl study report``
writes (``worker.study.results``): figure series with bands over seeds, heatmaps, progress,
and each claim with its statistic, interval and verdict. ``POST /studies/{name}/launch``
queues the study's missing runs, like ``ugarl study run``.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Query

from backend.api.deps import CodeVersionDep, ReadSessionDep, SessionDep, SettingsDep
from backend.errors import Invalid, NotFound
from backend.schemas.runs import RunsOut, run_out
from backend.schemas.studies import StudyDetail, StudyList
from backend.storage import runs as run_store
from backend.storage.studies import DbSource
from backend.validation import validate_config
from worker.contract.naming import run_name
from worker.study.model import Study, StudyError, list_studies, load_study
from worker.study.results import StudyRuns, compute, progress
from worker.study.select import group_runs, parse_seeds, plan, study_tag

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


def _seeds(text: str | None) -> list[int] | None:
    if not text:
        return None
    try:
        return parse_seeds(text)
    except StudyError as exc:
        raise Invalid.at(["query", "seeds"], str(exc)) from None


def _only(text: str | None) -> list[str] | None:
    return [s for s in (text or "").split(",") if s] or None


@router.get("/studies", response_model=StudyList)
def list_all(session: ReadSessionDep, settings: SettingsDep) -> dict[str, Any]:
    """Every study file with its progress (runs done / total)."""
    out = []
    for path in list_studies(settings.studies_dir):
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


@router.get("/studies/{name}", response_model=StudyDetail)
def get_study(
    name: str,
    session: ReadSessionDep,
    settings: SettingsDep,
    seeds: Annotated[str | None, Query(description="start:stop or a,b,c")] = None,
    only: Annotated[str | None, Query(description="Comma-separated figure ids.")] = None,
) -> dict[str, Any]:
    """The study's figures, progress and claims, computed from the stored runs."""
    study = _load(name, settings)
    try:
        return compute(study, DbSource(session), _seeds(seeds), _only(only))
    except StudyError as exc:
        raise Invalid.at(["query", "only"], str(exc)) from None


@router.post("/studies/{name}/launch", status_code=201, response_model=RunsOut)
def launch(
    name: str,
    session: SessionDep,
    settings: SettingsDep,
    code_version: CodeVersionDep,
    seeds: Annotated[str | None, Query(description="start:stop or a,b,c")] = None,
    only: Annotated[str | None, Query(description="Comma-separated figure ids.")] = None,
    fresh: Annotated[
        bool, Query(description="Start over even where a shorter run could be continued.")
    ] = False,
) -> dict[str, Any]:
    """Queue every run the study (or ``only`` its figures) lacks; nothing twice. A seed with
    a succeeded run at a smaller budget continues it (``storage.runs.continue_run``)."""
    study = _load(name, settings)
    stored = group_runs(study, DbSource(session).runs(study_tag(study)))
    try:
        subs = plan(study, stored, _only(only), _seeds(seeds), fresh=fresh)
    except StudyError as exc:
        raise Invalid.at(["query", "only"], str(exc)) from None
    created = []
    for sub in subs:
        items = []
        for seed in sub.seeds:
            cfg = validate_config({**sub.config, "seed": seed})
            items.append((cfg, run_name(cfg)))
        if items:
            created += run_store.create_runs(session, items, sub.tags, code_version)
        for seed, run_id in sub.continues.items():
            cfg = validate_config({**sub.config, "seed": seed})
            created.append(
                run_store.continue_run(
                    session, run_id, cfg, None, sub.tags, settings.data_dir, code_version
                )
            )
    return {"runs": [run_out(r) for r in created]}
