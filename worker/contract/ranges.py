"""The one parser of sweep values: what ``seed=0:3`` or ``dropout=0.1,0.2`` means.

The service parses a grid value given as text with :func:`parse_values`, so the
CLI, scripts and the browser form, which all send the text as typed, produce
the same runs. Syntax of ``text`` for a config field:

- ``a,b,c``: a list (``0.1,0.2``; ``nn,mc_dropout``; ``null`` for an unset field);
- ``start:stop`` or ``start:stop:step``: an integer range with the stop EXCLUDED,
  as in Python (``0:3`` is 0, 1, 2; ``0:10:2`` is 0, 2, 4, 6, 8), integer fields only;
- ``[...]``: a JSON list, for tuple fields (``[[1.3,0.9,0.5],[1.2,0.9,0.5]]``).

Every value is validated with the type and range of its ``TrainConfig`` field;
errors are :class:`RangeError`, whose message starts with the field's name.
"""

from __future__ import annotations

import difflib
import json
from functools import cache
from typing import Annotated, Any

from pydantic import TypeAdapter, ValidationError

from worker.contract.config import TrainConfig

#: Most values one range may stand for (``max_sweep_runs`` is at most 100,000): a range is
#: counted before it is built, so ``0:10**20`` is an error, not a 100-exabyte list.
MAX_RANGE_VALUES = 100_000


class RangeError(ValueError):
    """A grid value that cannot be parsed; ``field`` names the config field."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message


@cache
def _adapter(name: str) -> TypeAdapter[Any]:
    """A validator for one config field: its type plus its range constraints."""
    info = TrainConfig.model_fields[name]
    # a type expression built at run time: the checker cannot follow it, pydantic does
    annotated: Any = (
        Annotated[(info.annotation, *info.metadata)] if info.metadata else info.annotation
    )
    return TypeAdapter(annotated)


def check_field(name: str) -> None:
    """Raise :class:`RangeError` (with a spelling hint) unless ``name`` is a config field."""
    if name not in TrainConfig.model_fields:
        close = difflib.get_close_matches(name, list(TrainConfig.model_fields), n=1)
        hint = f" (did you mean '{close[0]}'?)" if close else ""
        raise RangeError(name, f"not a TrainConfig field{hint}")


def _value(name: str, token: Any) -> Any:
    ta = _adapter(name)
    try:
        if not isinstance(token, str):
            value = ta.validate_python(token)
        elif token.lower() in ("null", "none"):
            value = ta.validate_python(None)
        else:
            value = ta.validate_strings(token)
    except ValidationError as exc:
        msg = exc.errors()[0]["msg"]
        raise RangeError(name, f"invalid value {token!r}: {msg}") from None
    return list(value) if isinstance(value, tuple) else value  # tuples are JSON arrays


def int_range(name: str, spec: str) -> list[int]:
    """``'0:3'`` -> ``[0, 1, 2]``; ``'0:10:2'`` -> ``[0, 2, 4, 6, 8]`` (stop excluded)."""
    parts = spec.split(":")
    try:
        bounds = [int(p) for p in parts]
    except ValueError:
        raise RangeError(name, f"invalid range {spec!r}, expected start:stop[:step]") from None
    if len(bounds) not in (2, 3) or (len(bounds) == 3 and bounds[2] == 0):
        raise RangeError(name, f"invalid range {spec!r}, expected start:stop[:step]")
    start, stop, step = (*bounds, 1)[:3]
    count = max(0, -((start - stop) // step))  # ceil((stop - start) / step), any int size
    if count > MAX_RANGE_VALUES:
        raise RangeError(name, f"range {spec!r} has {count} values; at most {MAX_RANGE_VALUES}")
    if not count:
        raise RangeError(name, f"range {spec!r} is empty (stop is excluded)")
    return list(range(start, stop, step))


def parse_values(name: str, text: str) -> list[Any]:
    """The validated values that ``text`` stands for, for config field ``name``."""
    check_field(name)
    spec = text.strip()
    if not spec:
        raise RangeError(name, "no values given")
    if spec.startswith("["):
        try:
            raw = json.loads(spec)
        except json.JSONDecodeError as exc:
            raise RangeError(name, f"invalid JSON list {spec!r}: {exc}") from None
        if not isinstance(raw, list) or not raw:
            raise RangeError(name, "expected a non-empty JSON list of values")
        return [_value(name, v) for v in raw]
    if ":" in spec:
        if TrainConfig.model_fields[name].annotation is not int:
            raise RangeError(name, "ranges start:stop[:step] are for integer fields only")
        return [_value(name, v) for v in int_range(name, spec)]
    values = [_value(name, tok.strip()) for tok in spec.split(",") if tok.strip()]
    if not values:
        raise RangeError(name, "no values given")
    return values


def parse_grid_item(text: str) -> tuple[str, str]:
    """``'seed=0:3'`` -> ``('seed', '0:3')``: the field (checked) and its unparsed values."""
    if "=" not in text:
        raise RangeError("grid", f"{text!r}: expected NAME=VALUES, e.g. dropout=0.1,0.2")
    name, _, spec = text.partition("=")
    name, spec = name.strip(), spec.strip()
    check_field(name)
    if not spec:
        raise RangeError(name, "no values given")
    return name, spec
