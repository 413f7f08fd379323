"""Config validation and sweep-grid expansion, with errors that name the field.

Grid values given as text are parsed by ``worker.contract.ranges`` (the one range
syntax), so the CLI, scripts and the browser form produce the same runs.

``TrainConfig``'s cross-field checks raise ``"field: message"`` from a model
validator, which pydantic reports at the model's location; :func:`clean_errors`
moves such errors onto the named field so every 422 points at a field.
"""

from __future__ import annotations

import itertools
import json
import math
import re
from collections.abc import Sequence
from typing import Any

from pydantic import ValidationError

from backend.errors import Invalid
from backend.schemas.runs import StrictTrainConfig
from worker.contract.config import TrainConfig
from worker.contract.ranges import RangeError, parse_values

CONFIG_FIELDS: frozenset[str] = frozenset(TrainConfig.model_fields)

_FIELD_PREFIX = re.compile(r"^(?:Value error, )?([a-z_][a-z0-9_]*): ")


def clean_errors(
    errors: Sequence[Any],
    prefix: Sequence[str | int] = (),
    field_names: frozenset[str] = frozenset(),
) -> list[dict[str, Any]]:
    """JSON-safe pydantic errors, with ``prefix`` prepended to each ``loc``.

    Drops ``input`` (it can echo a large body) and stringifies ``ctx`` values
    (they can hold exception objects); appends the field named by a model-level
    "field: message" error to its ``loc``.
    """
    names = field_names or CONFIG_FIELDS
    out = []
    for err in errors:
        loc = [*prefix, *err.get("loc", ())]
        msg = str(err.get("msg", ""))
        m = _FIELD_PREFIX.match(msg)
        if m and m.group(1) in names and (not loc or loc[-1] != m.group(1)):
            loc.append(m.group(1))
        item: dict[str, Any] = {"loc": loc, "msg": msg, "type": err.get("type", "value_error")}
        if err.get("ctx"):
            item["ctx"] = {
                k: v if isinstance(v, int | float | str) else str(v) for k, v in err["ctx"].items()
            }
        out.append(item)
    return out


def validate_config(
    raw: dict[str, Any], prefix: Sequence[str | int] = ("body", "config")
) -> dict[str, Any]:
    """Validate one config with ``TrainConfig``; return its full JSON dump."""
    try:
        return StrictTrainConfig.model_validate(raw).model_dump(mode="json")
    except ValidationError as exc:
        raise Invalid(clean_errors(exc.errors(include_url=False), prefix)) from None


def _hashable(value: Any) -> str:
    return json.dumps(value, sort_keys=True)


def grid_count(grid: dict[str, list[Any]]) -> int:
    return math.prod(len(v) for v in grid.values()) if grid else 1


def parse_grid(grid: dict[str, list[Any] | str]) -> dict[str, list[Any]]:
    """Every grid field's value list: lists as given, text parsed in the range syntax.

    Unknown fields are left for :func:`check_grid` to report with the others.
    """
    out: dict[str, list[Any]] = {}
    errors: list[dict[str, Any]] = []
    for key, values in grid.items():
        if not isinstance(values, str) or key not in CONFIG_FIELDS:
            out[key] = values if isinstance(values, list) else [values]
            continue
        try:
            out[key] = parse_values(key, values)
        except RangeError as exc:
            errors.append({"loc": ["body", "grid", key], "msg": exc.message, "type": "value_error"})
    if errors:
        raise Invalid(errors)
    return out


def check_grid(base: dict[str, Any], grid: dict[str, list[Any]], max_runs: int) -> int:
    """Check field names, value lists and the combination count; return the count."""
    errors: list[dict[str, Any]] = []
    for key in base:
        if key not in CONFIG_FIELDS:
            errors.append(
                {
                    "loc": ["body", "base", key],
                    "msg": "Extra inputs are not permitted",
                    "type": "extra_forbidden",
                }
            )
    for key, values in grid.items():
        if key not in CONFIG_FIELDS:
            errors.append(
                {
                    "loc": ["body", "grid", key],
                    "msg": f"unknown config field '{key}'",
                    "type": "extra_forbidden",
                }
            )
        elif not values:
            errors.append(
                {
                    "loc": ["body", "grid", key],
                    "msg": "needs at least one value",
                    "type": "too_short",
                }
            )
        elif len({_hashable(v) for v in values}) != len(values):
            errors.append(
                {"loc": ["body", "grid", key], "msg": "duplicate values", "type": "value_error"}
            )
    if errors:
        raise Invalid(errors)
    count = grid_count(grid)
    if count > max_runs:
        sizes = " x ".join(f"{len(v)} {k}" for k, v in grid.items())
        raise Invalid.at(
            ["body", "grid"],
            f"the grid has {count} combinations ({sizes}); the limit is max_sweep_runs={max_runs}",
            "too_many_runs",
        )
    return count


def expand_grid(
    base: dict[str, Any], grid: dict[str, list[Any]], max_runs: int
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Every combination of a parsed grid as (validated config, the grid values that made it).

    An invalid combination raises a 422 whose loc names the field: under
    ``grid`` if the grid sets it, else under ``base``; the message names the
    combination.
    """
    check_grid(base, grid, max_runs)
    keys = list(grid)
    out = []
    for combo in itertools.product(*(grid[k] for k in keys)):
        point = dict(zip(keys, combo, strict=True))
        try:
            cfg = StrictTrainConfig.model_validate({**base, **point}).model_dump(mode="json")
        except ValidationError as exc:
            errors = clean_errors(exc.errors(include_url=False))
            for err in errors:
                field = err["loc"][0] if err["loc"] else None
                where = "grid" if field in point else "base"
                err["loc"] = ["body", where, *err["loc"]]
                if point:
                    err["msg"] = f"{err['msg']} (combination {json.dumps(point)})"
            raise Invalid(errors) from None
        out.append((cfg, point))
    return out
