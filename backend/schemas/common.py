"""Field types shared by the request models."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import ConfigDict, Field

STRICT = ConfigDict(extra="forbid", allow_inf_nan=False)

Tag = Annotated[str, Field(min_length=1, max_length=64)]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]
WorkerName = Annotated[str, Field(min_length=1, max_length=200)]
#: Timestamps are ISO 8601 UTC with offset (``2026-12-13T08:00:00.123456+00:00``).
Timestamp = Annotated[str, Field(examples=["2026-12-13T08:00:00.123456+00:00"])]


def iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat()
