"""Domain errors raised by the service layer; ``backend.app`` maps them to HTTP."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any


class ServiceError(Exception):
    """Base class; ``status`` is the HTTP status the API answers with."""

    status = 400

    def __init__(self, detail: Any) -> None:
        super().__init__(detail)
        self.detail = detail


class NotFound(ServiceError):
    status = 404


class Forbidden(ServiceError):
    """The caller lacks the credential this call needs (e.g. the run's lease)."""

    status = 403


class Conflict(ServiceError):
    """The request is valid but the run's state does not allow it."""

    status = 409


class Gone(ServiceError):
    """The resource existed but cannot be served any more (e.g. a lost checkpoint file)."""

    status = 410


class Invalid(ServiceError):
    """A 422 in FastAPI's shape: ``{"detail": [{"loc": [...], "msg": ..., "type": ...}]}``."""

    status = 422

    def __init__(self, errors: Sequence[dict[str, Any]]) -> None:
        super().__init__(list(errors))

    @classmethod
    def at(cls, loc: Sequence[str | int], msg: str, type_: str = "value_error") -> Invalid:
        return cls([{"loc": list(loc), "msg": msg, "type": type_}])


class Busy(ServiceError):
    """503 with ``Retry-After``: the server is at its bound for this kind of work."""

    status = 503

    def __init__(self, detail: Any, retry_after: int = 1) -> None:
        super().__init__(detail)
        self.headers = {"Retry-After": str(retry_after)}
