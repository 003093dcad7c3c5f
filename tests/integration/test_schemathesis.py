"""Schemathesis against a real server's OpenAPI schema, every operation: no 5xx, and every
answer matches the schema that documents it.

The server under fuzz is its own process on a copy of the session server's data (the
smoke dataset, its collectors and trained models), so generated ids and names often hit
real rows, and what the fuzzer writes (random datasets, policies, jobs, cancellations)
cannot disturb the other tests. Its job runner is off: a fuzzed job is queued, never
trained, which keeps the CPU for the requests. The token is set and sent, so every write
goes past the auth check; the 401 path has its own tests (test_auth.py).
"""

from __future__ import annotations

import secrets
import sqlite3
from collections.abc import Iterator

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error, response_schema_conformance

from server.app import ROUTERS
from shared.codec import CONTENT_TYPE
from tests.conftest import LiveServer, ServerFactory
from tests.integration.conftest import SMOKE_DATASET, copy_data_dir

pytestmark = pytest.mark.slow

TOKEN = f"fuzz-{secrets.token_hex(16)}"
MAX_EXAMPLES = 20
# Path parameters naming rows the copied data holds (the smoke dataset's first rows).
EXISTING_ROWS = {
    "name": SMOKE_DATASET,
    "episode_id": 1,
    "policy_id": 1,
    "job_id": 1,
    "model_id": 1,
    "adaptation_id": 1,
}


@pytest.fixture(scope="module")
def fuzz_server(
    live_server, smoke_models, tmp_path_factory: pytest.TempPathFactory
) -> Iterator[LiveServer]:
    root = tmp_path_factory.mktemp("fuzz")
    factory = ServerFactory(root)
    server = factory(env={"PANDR_TOKEN": TOKEN, "PANDR_RUN_JOBS": "false"}, start=False)
    copy_data_dir(live_server.data_dir, server.data_dir)
    try:
        yield server.start()
    finally:
        factory.stop_all()


@pytest.fixture(scope="module")
def api_schema(fuzz_server: LiveServer):
    return schemathesis.openapi.from_url(f"{fuzz_server.url}/openapi.json")


# The binary episode batch is fuzzed as raw bytes (the schema says string/binary); the
# structured binary cases (truncated, huge header, wrong tensors) are in test_hostile.py
# and test_store_bad_input.py.
schemathesis.serializer.alias(CONTENT_TYPE, "application/octet-stream")

# From the routers themselves, so that pytest names one test per operation; the cases
# come from the live server's schema.
OPERATIONS = sorted(
    {
        (method, route.path)
        for router in ROUTERS
        for route in router.routes
        for method in route.methods
    }
)


@pytest.mark.parametrize(("method", "path"), OPERATIONS, ids=[f"{m} {p}" for m, p in OPERATIONS])
def test_no_server_error_and_answers_match_the_schema(api_schema, method: str, path: str) -> None:
    operation = api_schema[path][method]
    # Valid and invalid inputs mixed: some operations (no parameters, or only a string in
    # the path) have no invalid input at all, and the valid half still runs for them. A
    # third share puts rows that exist in the path, so that answers with bodies are checked.
    cases = operation.as_strategy(generation_mode=GenerationMode.POSITIVE) | operation.as_strategy(
        generation_mode=GenerationMode.NEGATIVE
    )
    existing = {name: value for name, value in EXISTING_ROWS.items() if f"{{{name}}}" in path}
    if existing:
        cases |= operation.as_strategy(
            generation_mode=GenerationMode.POSITIVE, path_parameters=existing
        )

    @given(case=cases)
    @settings(
        max_examples=MAX_EXAMPLES,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=list(HealthCheck),
    )
    def check(case) -> None:
        case.call_and_validate(
            headers={"Authorization": f"Bearer {TOKEN}"},
            timeout=60,
            checks=[not_a_server_error, response_schema_conformance],
        )

    check()


def test_the_fuzzed_server_is_still_sound(fuzz_server: LiveServer) -> None:
    """After the fuzz: the database passes its integrity check and nothing crashed."""
    with sqlite3.connect(fuzz_server.data_dir / "pandr.sqlite3") as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    assert "Traceback" not in fuzz_server.log()
