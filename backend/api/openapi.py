"""What ``/openapi.json`` says beyond the routes' success bodies: their error answers.

Routes declare the statuses they answer with ``responses=errors(404, 409)``; every ``/api``
route also declares the boundary's (``backend/security.py``, the store's 503) through
:data:`BOUNDARY` on the router tree, so a client generated from the document can type each
status it may see, all with the one body :class:`backend.schemas.errors.ErrorOut`.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI

from backend.schemas.errors import ErrorOut

#: Why the API answers each error status (docs/api.md).
REASONS: dict[int, str] = {
    400: "Host header names another server (DNS rebinding guard)",
    401: "Bearer token missing or wrong",
    403: "Cross-origin browser request, a token of the other kind, or not the run's lease holder",
    404: "Not found",
    409: "The resource's state does not allow it",
    410: "The stored file is gone or does not match its recorded size and SHA-256",
    413: "Request body over its limit",
    415: "Request body is not application/json",
    422: "Invalid request: the list names each field and why",
    503: "Busy (database locked, or at the bound for this kind of work): retry after Retry-After",
}

ERROR_CONTENT = {"schema": {"$ref": "#/components/schemas/ErrorOut"}}
RETRY_AFTER = {
    "Retry-After": {"description": "Seconds to wait before retrying", "schema": {"type": "integer"}}
}


def errors(*codes: int) -> dict[int | str, dict[str, Any]]:
    """``responses=`` entries for ``codes``, each with its reason and the error body."""
    out: dict[int | str, dict[str, Any]] = {}
    for code in codes:
        entry: dict[str, Any] = {"model": ErrorOut, "description": REASONS[code]}
        if code == 503:
            entry["headers"] = RETRY_AFTER
        out[code] = entry
    return out


#: The success answer of a CSV export.
CSV_OK: dict[int | str, dict[str, Any]] = {
    200: {"description": "CSV text", "content": {"text/csv": {"schema": {"type": "string"}}}}
}

#: What any ``/api`` route may answer before or around its own work: the Host and Origin
#: guards, the token check, a malformed request, a busy store.
BOUNDARY = errors(400, 401, 403, 422, 503)
#: Routes that take a JSON body: BodyGuard's limit and content type.
JSON_BODY = errors(413, 415)


class OpenAPI31App(FastAPI):
    """The app whose ``/openapi.json`` is valid for the OpenAPI 3.1 it declares.

    FastAPI describes a server-sent event stream with ``itemSchema`` (an OpenAPI 3.2
    keyword); 3.1 says ``schema`` (the stream is text), and each event's schema stays as the
    extension ``x-itemSchema``. FastAPI also files a route's error bodies under the route's
    own media type (an event stream, a file); they are JSON.
    """

    def openapi(self) -> dict[str, Any]:
        if self.openapi_schema is None:
            spec = super().openapi()
            for item in spec.get("paths", {}).values():
                for op in item.values():
                    for code, answer in op.get("responses", {}).items():
                        content = answer.get("content", {})
                        for media in content.values():
                            if "itemSchema" in media:
                                media["x-itemSchema"] = media.pop("itemSchema")
                                media["schema"] = {"type": "string"}
                        if int(code) >= 400 and content:
                            answer["content"] = {"application/json": ERROR_CONTENT}
            self.openapi_schema = spec
        return self.openapi_schema
