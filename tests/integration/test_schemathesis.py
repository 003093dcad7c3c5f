"""Schemathesis against a real server's OpenAPI schema, every operation: no 5xx, and every
answer matches the schema that documents it; then its stateful phase, which follows the
schema's links (server/openapi.py) from one answer's ids to the next request; and at the
end, every operation answered 2xx at least once in one phase or the other.

The server under fuzz is its own process on a copy of the session server's data (the
smoke dataset, its collectors and trained models), so generated ids and names often hit
real rows, and what the fuzzer writes (random datasets, policies, jobs, cancellations)
cannot disturb the other tests. Its job runner is off: a fuzzed job is queued, never
trained, which keeps the CPU for the requests. The token is set and sent, so every write
goes past the auth check; the 401 path has its own tests (test_auth.py).

Five operations take bodies that generated data cannot get right, or hardly ever:
episodes and contexts must have the widths of the dataset's or the model's domain, policy
weights must be a safetensors file, and a job's `config` may only hold the training
config's fields (the schema leaves it free-form) on a dataset with episodes. A schema
hook mixes explicit valid bodies for them (`example_bodies`, on the copied smoke dataset
and its pandr model) into the generated ones.
"""

from __future__ import annotations

import base64
import secrets
import sqlite3
from collections import Counter
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
import safetensors.numpy
import schemathesis
from hypothesis import HealthCheck, Phase, given, settings
from hypothesis import strategies as st
from hypothesis.errors import FlakyStrategyDefinition
from schemathesis import Case, GenerationMode
from schemathesis.checks import CheckFunction, not_a_server_error, response_schema_conformance
from schemathesis.config import SchemathesisConfig
from schemathesis.core.failures import FailureGroup
from schemathesis.core.transport import Response
from schemathesis.hooks import HookContext

from server.app import ROUTERS
from shared.codec import CONTENT_TYPE
from shared.domains import get_domain
from tests.conftest import LiveServer, ServerFactory
from tests.integration.conftest import DOMAIN, SMOKE_DATASET, copy_data_dir

pytestmark = pytest.mark.slow

TOKEN = f"fuzz-{secrets.token_hex(16)}"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
CHECKS = [not_a_server_error, response_schema_conformance]
MAX_EXAMPLES = 20
# The stateful phase: SCENARIOS scenarios of up to STEPS calls each. Hypothesis may end a
# run early when a scenario it replays meets rows that have changed since
# (FlakyStrategyDefinition: no check failed; schemathesis' own runner restarts then too),
# so it runs again for the scenarios left, MAX_RUNS times at most.
SCENARIOS = 30
STEPS = 25
MAX_RUNS = 4
# Path parameters naming rows the copied data holds (the smoke dataset's first rows); the
# job is one queued on the fuzzed server (`existing_rows`): the copied ones have finished,
# and cancelling a finished job is a 409, so only one still queued can answer DELETE 2xx.
EXISTING_ROWS = {
    "name": SMOKE_DATASET,
    "episode_id": 1,
    "policy_id": 1,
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
def existing_rows(fuzz_server: LiveServer) -> dict[str, Any]:
    """EXISTING_ROWS and a job queued for them (the fuzzed server's runner is off)."""
    job = fuzz_server.client(token=TOKEN).submit_job(SMOKE_DATASET, "pandr", preset="smoke")
    return {**EXISTING_ROWS, "job_id": job["id"]}


@dataclass
class Record:
    """What the phases saw: the 2xx answers of each operation, the checks that failed, and
    the phases that ran to their end (each operation's stateless test, and "stateful")."""

    reached: Counter[str] = field(default_factory=Counter)
    failures: list[str] = field(default_factory=list)
    completed: set[str] = field(default_factory=set)
    scenarios: int = 0

    def validate(self, case: Case, response: Response, **transport: Any) -> None:
        if 200 <= response.status_code < 300:
            self.reached[case.operation.label] += 1
        try:
            case.validate_response(response, checks=CHECKS, **transport)
        except FailureGroup as failures:
            self.failures.extend(
                f"{case.operation.label}: {failure}" for failure in failures.exceptions
            )
            raise


@pytest.fixture(scope="module")
def record() -> Record:
    return Record()


def example_bodies(model: int) -> dict[str, tuple[dict[str, Any], dict[str, Any]]]:
    """Operation -> (path parameters, body) of a valid request on the copied smoke data."""
    spec = get_domain(DOMAIN)
    state, action = [0.0] * spec.observation_dim, [0.0] * spec.action_dim
    context = {
        "observations": [state],
        "actions": [action],
        "rewards": [0.0],
        "next_observations": [state],
    }
    episode = {"observations": [state, state], "actions": [action], "rewards": [0.0]}
    weights = safetensors.numpy.save({"w": np.zeros(2, dtype=np.float32)})
    policy = {"domain": DOMAIN, "architecture": {}, "weights": base64.b64encode(weights).decode()}
    return {
        "POST /datasets/{name}/episodes": ({"name": SMOKE_DATASET}, {"episodes": [episode]}),
        "POST /policies": ({}, policy),
        "POST /jobs": ({}, {"dataset": SMOKE_DATASET, "algorithm": "pandr", "preset": "smoke"}),
        "POST /infer-context": ({}, {"model": model, "context": context}),
        "POST /adapt": (
            {},
            {"model": model, "context": context, "initial_states": [state], "steps": 2},
        ),
    }


def with_example(path: dict[str, Any], body: dict[str, Any]) -> Callable[[Case], Case]:
    def apply(case: Case) -> Case:
        case.path_parameters = {**case.path_parameters, **path}
        case.body = body
        case.media_type = "application/json"
        return case

    return apply


@pytest.fixture(scope="module")
def api_schema(fuzz_server: LiveServer, smoke_models: dict[str, dict]):
    # schemathesis' own link inference off: the stateful phase follows the schema's links
    config = SchemathesisConfig.from_dict(
        {"phases": {"stateful": {"inference": {"algorithms": []}}}}
    )
    schema = schemathesis.openapi.from_url(f"{fuzz_server.url}/openapi.json", config=config)
    examples = example_bodies(smoke_models["pandr"]["model"])

    @schema.hook("before_generate_case")
    def mix_in_examples(
        context: HookContext, cases: st.SearchStrategy[Case]
    ) -> st.SearchStrategy[Case]:
        example = examples.get(context.operation.label)
        return cases if example is None else cases | cases.map(with_example(*example))

    return schema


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
def test_no_server_error_and_answers_match_the_schema(
    api_schema, existing_rows: dict[str, Any], record: Record, method: str, path: str
) -> None:
    operation = api_schema[path][method]
    # Valid and invalid inputs mixed: some operations (no parameters, or only a string in
    # the path) have no invalid input at all, and the valid half still runs for them. A
    # third share puts rows that exist in the path, so that answers with bodies are checked.
    cases = operation.as_strategy(generation_mode=GenerationMode.POSITIVE) | operation.as_strategy(
        generation_mode=GenerationMode.NEGATIVE
    )
    existing = {name: value for name, value in existing_rows.items() if f"{{{name}}}" in path}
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
        record.validate(case, case.call(headers=AUTH, timeout=60))

    check()
    record.completed.add(f"{method} {path}")


def scenario_settings(scenarios: int) -> settings:
    return settings(
        max_examples=scenarios,
        stateful_step_count=STEPS,
        deadline=None,
        database=None,
        phases=[Phase.generate],
        suppress_health_check=list(HealthCheck),
    )


def test_stateful_no_server_error_and_answers_match_the_schema(api_schema, record: Record) -> None:
    """The stateful phase: scenarios that chain calls along the schema's links."""

    class Workflow(api_schema.as_state_machine()):
        def setup(self) -> None:
            record.scenarios += 1

        def get_call_kwargs(self, case: Case) -> dict[str, Any]:
            return {"headers": AUTH, "timeout": 60}

        def validate_response(
            self,
            response: Response,
            case: Case,
            additional_checks: list[CheckFunction] | None = None,
            **kwargs: Any,
        ) -> None:
            record.validate(case, response, transport_kwargs=kwargs, recorder=self.recorder)

    for _run in range(MAX_RUNS):
        if record.scenarios >= SCENARIOS:
            break
        try:
            Workflow.run(settings=scenario_settings(SCENARIOS - record.scenarios))
        except FlakyStrategyDefinition:
            pass  # the run ended early (see SCENARIOS); a failed check is in `failures`
    assert record.failures == []
    record.completed.add("stateful")


def test_every_operation_answered_2xx_in_a_phase(api_schema, record: Record) -> None:
    if record.completed != {f"{method} {path}" for method, path in OPERATIONS} | {"stateful"}:
        pytest.skip("needs every phase of this module to have run before it")
    everything = {
        f"{method.upper()} {path}"
        for path, methods in api_schema.raw_schema["paths"].items()
        for method in methods
    }
    assert everything - set(record.reached) == set(), record.reached


def test_the_fuzzed_server_is_still_sound(fuzz_server: LiveServer) -> None:
    """After the fuzz: the database passes its integrity check and nothing crashed."""
    with sqlite3.connect(fuzz_server.data_dir / "pandr.sqlite3") as db:
        assert db.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    assert "Traceback" not in fuzz_server.log()
