"""schemathesis against our own OpenAPI, on a real server: generated requests to every
operation (valid and invalid) never get a 5xx, and every answer matches the schema.

Bounded: a few dozen examples per operation, so it stays a test, not a campaign.
"""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis.errors import Unsatisfiable
from schemathesis.checks import not_a_server_error
from schemathesis.generation import GenerationMode
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from serving import ServeProcess

CHECKS = [not_a_server_error, status_code_conformance, content_type_conformance,
          response_schema_conformance]  # fmt: skip


@pytest.fixture(scope="module")
def served(tmp_path_factory: pytest.TempPathFactory) -> Iterator[ServeProcess]:
    server = ServeProcess(tmp_path_factory.mktemp("fuzz") / "fuzz.db").start()
    # One drive with data, so that generated ids sometimes hit a real one.
    assert server.http.post("/api/v1/drives", json={"id": "m1"}).status_code == 201
    try:
        yield server
    finally:
        server.close()


@pytest.fixture(scope="module")
def api_schema(served: ServeProcess) -> Any:
    return schemathesis.openapi.from_url(served.url + "/openapi.json")


@pytest.mark.parametrize("mode", [GenerationMode.POSITIVE, GenerationMode.NEGATIVE])
def test_no_server_error_and_answers_match_the_schema(
    api_schema: Any, served: ServeProcess, mode: GenerationMode
) -> None:
    """Every operation, with data that fits the schema and with data that does not."""
    operations = [r.ok() for r in api_schema.get_all_operations()]
    assert len(operations) >= 15
    fuzzed = 0
    for op in operations:

        @given(case=op.as_strategy(generation_mode=mode))
        @settings(max_examples=25, deadline=None, database=None,
                  phases=[Phase.explicit, Phase.generate],
                  suppress_health_check=list(HealthCheck))  # fmt: skip
        def check(case: Any) -> None:
            case.call_and_validate(base_url=served.url, headers=served.headers, checks=CHECKS)

        try:
            check()
        except Unsatisfiable:  # no input to make invalid (e.g. GET /whoami): nothing to do
            assert mode is GenerationMode.NEGATIVE
            continue
        fuzzed += 1
    # Negative: the operations whose only inputs are free strings (a drive id in the path)
    # have nothing invalid to send; the others, every body among them, were fuzzed.
    assert fuzzed == len(operations) if mode is GenerationMode.POSITIVE else fuzzed >= 8


def test_the_schema_documents_every_error_status(api_schema: Any) -> None:
    for path, ops in api_schema.raw_schema["paths"].items():
        for method, op in ops.items():
            missing = {"401", "403", "422", "429"} - set(op["responses"])
            assert not missing, (method, path, missing)
