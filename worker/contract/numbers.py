"""JSON-safe numbers: the API stores strict JSON, so NaN and infinities become ``null``."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any


def finite_or_none(value: float | None) -> float | None:
    """``value`` if it is a finite number, else ``None``."""
    return value if value is None or math.isfinite(value) else None


def jsonable(value: Any) -> Any:
    """A JSON-safe deep copy: numpy to Python, tuples to lists, NaN/inf to ``None``.

    Copying (not just checking) matters on the worker: a record handed to a
    reporter must not change when the training loop later writes into its arrays.
    numpy values are recognised by their ``tolist``/``item`` methods, so this
    module does not import numpy.
    """
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, bool | int | str) or value is None:
        return value
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    if hasattr(value, "tolist"):  # numpy arrays and scalars
        return jsonable(value.tolist())
    if hasattr(value, "item"):
        return jsonable(value.item())
    return value
