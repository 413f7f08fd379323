"""OpenAPI documents every route's response and the run statuses the UI reads (in-process app)."""

from __future__ import annotations

import pytest
from fastapi.testclient import TestClient
from openapi_spec_validator import validate

from worker.contract.statuses import ACTIVE_STATUSES, FINISHED_STATUSES, RUN_STATUSES

#: Routes whose success response is not JSON (they declare their media type instead).
NOT_JSON = {
    ("delete", "/api/runs/{run_id}"),
    ("delete", "/api/sweeps/{sweep_id}"),
    ("get", "/api/runs/{run_id}/metrics.csv"),
    ("get", "/api/sweeps/{sweep_id}/metrics.csv"),
    ("get", "/api/worker/runs/{run_id}/checkpoint"),
    ("get", "/api/worker/runs/{run_id}/recording"),
    ("get", "/api/runs/{run_id}/recording.rrd"),
    ("get", "/api/events"),
    ("get", "/api/runs/{run_id}/recording.rrd"),
    ("get", "/api/worker/runs/{run_id}/recording"),
}


@pytest.mark.slow
def test_every_json_route_declares_its_response_model(app: TestClient) -> None:
    spec = app.get("http://localhost/openapi.json").json()
    missing = []
    for path, methods in spec["paths"].items():
        for method, op in methods.items():
            if (method, path) in NOT_JSON:
                continue
            ok = next((op["responses"][c] for c in ("200", "201") if c in op["responses"]), {})
            schema = ok.get("content", {}).get("application/json", {}).get("schema", {})
            if "$ref" not in schema:
                missing.append(f"{method.upper()} {path}")
    assert missing == []
    assert len(spec["paths"]) >= 20


def test_schema_lists_the_run_statuses(app: TestClient) -> None:
    body = app.get("/schema").json()
    assert body["properties"]["critic"] and body["defaults"]["task"]
    assert body["run_statuses"] == {
        "all": list(RUN_STATUSES),
        "active": [s for s in RUN_STATUSES if s in ACTIVE_STATUSES],
        "finished": [s for s in RUN_STATUSES if s in FINISHED_STATUSES],
        "cancellable": ["queued", "running"],
        "retryable": ["failed", "cancelled"],
    }


@pytest.mark.slow
def test_the_document_is_valid_openapi_and_every_error_has_the_error_body(app: TestClient) -> None:
    """A client generator reads the document as the version it declares; each error status a
    route declares carries the one error body (the statuses themselves: test_fuzz.py)."""
    spec = app.get("http://localhost/openapi.json").json()
    assert spec["openapi"] == "3.1.0"
    validate(spec)  # raises naming the first place that is not OpenAPI 3.1
    error = {"$ref": "#/components/schemas/ErrorOut"}
    for path, methods in spec["paths"].items():
        for method, op in methods.items():
            codes = {int(c) for c in op["responses"]}
            assert {400, 401, 403, 422, 503} <= codes, f"{method} {path}"
            if "{" in path:
                assert 404 in codes, f"{method} {path}"
            for code, answer in op["responses"].items():
                if int(code) >= 400:
                    assert answer["content"]["application/json"]["schema"] == error
