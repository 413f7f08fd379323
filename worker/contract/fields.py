"""Field types of the wire models: what every integer and text the API takes must satisfy.

Written here, not in ``backend/schemas``, because the worker protocol (``protocol.py``) and the
record models (``records.py``) are built from them and the client imports those.
"""

from __future__ import annotations

from typing import Annotated

from annotated_types import Ge, Le
from pydantic import AfterValidator, ConfigDict, Field

#: Request bodies reject unknown fields and NaN/Infinity.
STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)

INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1
#: Every integer the API takes in a path, query, header or body: SQLite's integers are
#: signed 64-bit, so a larger one would overflow in the driver (a 500) instead of a 422.
Int64 = Annotated[int, Ge(INT64_MIN), Le(INT64_MAX)]
#: A non-negative Int64 (episodes, epochs, env steps, offsets).
Count = Annotated[int, Ge(0), Le(INT64_MAX)]


def _plain_text(value: str) -> str:
    # A NUL is stored but never matched by a search; a lone surrogate cannot be encoded.
    if "\x00" in value:
        raise ValueError("must not contain NUL bytes")
    try:
        value.encode("utf-8")
    except UnicodeEncodeError:
        raise ValueError("must be valid Unicode (no unpaired surrogates)") from None
    return value


#: Text that is stored and searched: no NUL bytes, encodable as UTF-8.
Text = Annotated[str, AfterValidator(_plain_text)]
#: The longest run or sweep name the API stores (``worker.study.select`` keeps study names
#: within it).
NAME_MAX = 200
#: A run's or sweep's name.
Name = Annotated[Text, Field(min_length=1, max_length=NAME_MAX)]
#: A worker names itself ``host:pid`` (``worker.client.http.worker_id``).
WorkerName = Annotated[Text, Field(min_length=1, max_length=200)]
#: Timestamps are ISO 8601 UTC with offset (``2026-12-13T08:00:00.123456+00:00``).
Timestamp = Annotated[str, Field(examples=["2026-12-13T08:00:00.123456+00:00"])]
