"""Schemathesis against a real ``ugarl serve`` (loopback): requests generated from
``/openapi.json`` get no 5xx, only status codes the document declares, and bodies that match
their declared schema, so a client generated from the document can type every answer.

Bounded: ``EXAMPLES`` valid and as many invalid generated requests per operation (about 40
operations), no shrinking; the module takes ~40 s on 2 cores at load average 10.
"""

from __future__ import annotations

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis import GenerationMode
from schemathesis.checks import (
    content_type_conformance,
    not_a_server_error,
    response_schema_conformance,
    status_code_conformance,
)

from tests.support.server import LiveServer

pytestmark = pytest.mark.slow

EXAMPLES = 8

#: Operations left out, and why: the event stream never ends (test_events.py reads it);
#: a Fig. 2 job trains six models for ~20 s of CPU (test_bnn.py starts one on purpose).
SKIPPED = {("GET", "/api/events"), ("POST", "/api/bnn/moons")}


CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
]


def failures_of(operation: schemathesis.APIOperation, mode: GenerationMode) -> list[str]:
    """What ``EXAMPLES`` generated requests of ``operation`` found wrong (empty: nothing)."""
    found: list[str] = []

    @given(case=operation.as_strategy(generation_mode=mode))
    @settings(
        max_examples=EXAMPLES,
        deadline=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
        derandomize=True,
        database=None,
    )
    def check(case: schemathesis.Case) -> None:
        try:
            case.call_and_validate(checks=CHECKS, timeout=30)
        except Exception as exc:  # every failure of every operation is reported together
            found.append(f"{operation.label} ({mode.value}): {str(exc)[:600]}")
            raise

    try:
        check()
    except Unsatisfiable:
        pass  # negative mode of an operation with no parameters: nothing can be made invalid
    except Exception as exc:
        if not found:
            found.append(f"{operation.label} ({mode.value}): {type(exc).__name__}: {exc}")
    return found[:1]  # hypothesis replays the failing example: one report per operation


@pytest.mark.single_store  # the document and the guards are the same on either engine
def test_every_answer_is_declared_and_none_is_a_server_error(shared_server: LiveServer) -> None:
    schema = schemathesis.openapi.from_url(f"{shared_server.url}/openapi.json")
    operations = [r.ok() for r in schema.get_all_operations()]
    tested = [op for op in operations if (op.method.upper(), op.path) not in SKIPPED]
    assert len(tested) >= 35 and len(tested) == len(operations) - len(SKIPPED)
    failures = [
        f
        for op in tested
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
        for f in failures_of(op, mode)
    ]
    assert not failures, "\n\n".join(failures)
