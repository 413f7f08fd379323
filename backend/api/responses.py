"""Responses the routes build from text the storage layer already serialised."""

from __future__ import annotations

import json
from typing import Any

from fastapi import Response


def json_response(body: str | dict[str, Any]) -> Response:
    """JSON text (or a dict) as a response, skipping FastAPI's re-validation of large bodies."""
    text = body if isinstance(body, str) else json.dumps(body, allow_nan=False)
    return Response(text, media_type="application/json")


CSV = "text/csv"


def csv_headers(filename: str) -> dict[str, str]:
    """Download as ``filename`` (server-generated: digits and a fixed word, no quoting needed)."""
    return {"Content-Disposition": f'attachment; filename="{filename}"'}


def csv_response(text: str, filename: str) -> Response:
    return Response(text, media_type=CSV, headers=csv_headers(filename))
