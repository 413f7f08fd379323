"""Field types shared by the request models (the wire ones come from ``worker.contract.fields``)."""

from __future__ import annotations

from datetime import datetime
from typing import Annotated

from pydantic import Field

from worker.contract.fields import (
    INT64_MAX,
    INT64_MIN,
    STRICT,
    Count,
    Int64,
    Name,
    Text,
    Timestamp,
    WorkerName,
)

__all__ = [
    "INT64_MAX",
    "INT64_MIN",
    "STRICT",
    "Count",
    "Int64",
    "Name",
    "Seed",
    "Tag",
    "Text",
    "Timestamp",
    "WorkerName",
    "iso",
]

Tag = Annotated[Text, Field(min_length=1, max_length=64)]
Seed = Annotated[int, Field(ge=0, le=2**31 - 1)]


def iso(value: datetime | None) -> str | None:
    return None if value is None else value.isoformat()
