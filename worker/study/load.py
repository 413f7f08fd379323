"""Reading a study file: ``studies/<name>.toml`` parsed into :class:`~worker.study.model.Study`.

:func:`load_study` also checks that every line, row and claim picks exactly one config of its
figure (:func:`worker.study.select.check_selections`), so an ambiguous or empty selection
fails at load time. The model itself (:mod:`worker.study.model`) imports neither this module
nor the selection rules.
"""

from __future__ import annotations

import tomllib
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from worker.study.model import STUDIES_DIR, Study, StudyError
from worker.study.select import check_selections


def parse_study(data: dict[str, Any], where: str = "study") -> Study:
    """Validate a parsed study document, then check every selection against its configs."""
    try:
        study = Study.model_validate(data)
    except ValidationError as exc:
        lines = []
        for err in exc.errors(include_url=False):
            loc = ".".join(str(p) for p in err["loc"])
            lines.append(f"{where}: {loc}: {err['msg']}" if loc else f"{where}: {err['msg']}")
        raise StudyError("\n".join(lines)) from None
    check_selections(study)
    return study


def study_path(name_or_path: str | Path, directory: Path = STUDIES_DIR) -> Path:
    """A study's file: a path as given, or ``<directory>/<name>.toml`` for a bare name."""
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.parent != Path("."):
        return p
    return directory / f"{name_or_path}.toml"


def load_study(name_or_path: str | Path, directory: Path = STUDIES_DIR) -> Study:
    path = study_path(name_or_path, directory)
    if not path.is_file():
        raise StudyError(f"no study file {path}")
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except tomllib.TOMLDecodeError as exc:
        raise StudyError(f"{path}: {exc}") from None
    return parse_study(data, str(path))


def list_studies(directory: Path = STUDIES_DIR) -> list[Path]:
    return sorted(directory.glob("*.toml")) if directory.is_dir() else []
