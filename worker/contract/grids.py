"""The grid codec: sigma grids travel as base64 of row-major little-endian float32.

A quarter of the size of a JSON list of numbers, and bit-exact. The worker
encodes (:func:`encode_grid`), the service checks and stores the raw bytes
(:func:`decode_grid_bytes`) and serves them back encoded (:func:`encode_grid_bytes`).
"""

from __future__ import annotations

import base64
import binascii
from typing import Any

import numpy as np

from worker.contract.numbers import jsonable

#: The on-wire and stored element type of grid values.
DTYPE = "<f4"
ITEM_BYTES = 4


def encode_grid_bytes(raw: bytes) -> str:
    """Already little-endian float32 bytes as base64 text."""
    return base64.b64encode(raw).decode("ascii")


def encode_grid_values(values: Any) -> str:
    """Row-major float32 little-endian bytes of ``values`` as base64 text."""
    return encode_grid_bytes(np.ascontiguousarray(values, dtype=DTYPE).tobytes())


def decode_grid_bytes(data: str, shape: tuple[int, int] | list[int]) -> bytes:
    """The raw float32 bytes of ``data``, checked against ``shape``.

    Raises ``ValueError`` with a message fit for the user (bad base64, wrong size).
    """
    rows, cols = shape
    try:
        raw = base64.b64decode(data, validate=True)
    except (binascii.Error, ValueError):
        raise ValueError("not valid base64") from None
    expected = rows * cols * ITEM_BYTES
    if len(raw) != expected:
        raise ValueError(f"{len(raw)} bytes, expected {rows}x{cols} float32 = {expected}")
    return raw


def decode_grid_values(data: str, shape: tuple[int, int] | list[int]) -> np.ndarray:
    """The ``[rows, cols]`` float32 array encoded in ``data``."""
    return np.frombuffer(decode_grid_bytes(data, shape), dtype=DTYPE).reshape(tuple(shape))


def encode_grid(grid: dict[str, Any]) -> dict[str, Any]:
    """A JSON-safe grid record whose values travel as ``values_b64``.

    Accepts a record with either ``values`` (any array-like) or ``values_b64``.
    """
    out = {k: jsonable(v) for k, v in grid.items() if k not in ("values", "values_b64")}
    if "values_b64" in grid:
        out["values_b64"] = grid["values_b64"]
    else:
        values = np.asarray(grid["values"], dtype=np.float32)
        out.setdefault("shape", list(values.shape))
        out["values_b64"] = encode_grid_values(values)
    return out
