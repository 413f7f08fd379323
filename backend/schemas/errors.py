"""The one error body of every non-2xx answer: FastAPI's ``{"detail": ...}``."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class ErrorItem(BaseModel):
    """One thing a 422 found wrong, in FastAPI's shape (``backend.errors.Invalid``)."""

    model_config = ConfigDict(extra="allow")

    loc: list[str | int] = Field(description="Where: body, query, path or header, then the field.")
    msg: str
    type: str


class ErrorOut(BaseModel):
    """What went wrong: a sentence, or for a 422 the list of fields and why."""

    detail: str | list[ErrorItem]
