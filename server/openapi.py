"""The OpenAPI schema as the server really answers: error bodies and bearer security.

FastAPI documents its own 422 body (a list of error objects); pandr answers every error
as `{"detail": "<field>: <problem>"}` (server/api/errors.py), so the schema says that,
for 422 and, as the `default` answer, for every other error status an operation may give
(401, 404, 409, 413, 415, 503). Operations that check the token (server/auth.py's rule)
say so (`secure_schema`). A body schema given by hand (`openapi_extra`, from pydantic)
brings its own `$defs`, which the document's `#/$defs/...` cannot reach: they move to the
components.

Links (LINKS) say where an answer's ids go next: the dataset a POST /datasets created to
its GET, an episode's id to GET /episodes/{episode_id}, a job's model to GET /models/...,
so that tools which follow links (schemathesis' stateful phase) call each operation on
rows that exist.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from server.api.errors import ERROR_SCHEMA
from server.auth import requires_token
from server.settings import Settings

VALIDATION_ERROR = "HTTPValidationError"
COMPONENTS_REF = "#/components/schemas/"
LOCAL_REF = "#/$defs/"
SCHEME_NAME = "bearer"


def document_errors(schema: dict[str, Any]) -> None:
    components = schema.setdefault("components", {}).setdefault("schemas", {})
    if VALIDATION_ERROR in components:
        components[VALIDATION_ERROR] = ERROR_SCHEMA
        components.pop("ValidationError", None)
    for operations in schema.get("paths", {}).values():
        for operation in operations.values():
            operation.setdefault("responses", {}).setdefault(
                "default",
                {
                    "description": "an error: `detail` names the field and the problem",
                    "content": {"application/json": {"schema": ERROR_SCHEMA}},
                },
            )


def hoist_definitions(schema: dict[str, Any]) -> None:
    """Move every `$defs` under the paths to the components, and its references with it."""
    components = schema.setdefault("components", {}).setdefault("schemas", {})

    def visit(node: Any) -> None:
        if isinstance(node, list):
            for child in node:
                visit(child)
        if not isinstance(node, dict):
            return
        for name, definition in node.pop("$defs", {}).items():
            visit(definition)
            if components.setdefault(name, definition) != definition:
                raise ValueError(f"OpenAPI: two different schemas are named {name!r}")
        ref = node.get("$ref")
        if isinstance(ref, str) and ref.startswith(LOCAL_REF):
            node["$ref"] = COMPONENTS_REF + ref.removeprefix(LOCAL_REF)
        for child in node.values():
            visit(child)

    visit(schema.get("paths", {}))


@dataclass(frozen=True)
class Link:
    """`source` answering `status` gives `target` its `parameters` (`path.x`, `query.x`)
    and body fields, each a runtime expression (`$response.body#/id`, `$request.path.name`)."""

    source: str
    status: str
    target: str
    parameters: dict[str, str] = field(default_factory=dict)
    body: dict[str, str] | None = None


def _each(source: str, status: str, targets: list[str], parameters: dict[str, str]) -> list[Link]:
    return [Link(source, status, target, parameters) for target in targets]


_DATASET = ["GET /datasets/{name}", "GET /datasets/{name}/summary"]
_DATASET += ["GET /datasets/{name}/episodes", "POST /datasets/{name}/episodes"]
_POLICY = ["GET /policies/{policy_id}", "GET /policies/{policy_id}/weights"]
_JOB = ["GET /jobs/{job_id}", "DELETE /jobs/{job_id}"]
_MODEL = ["GET /models/{model_id}", "GET /models/{model_id}/weights"]
_MODEL += ["GET /models/{model_id}/decoder", "GET /models/{model_id}/value"]
_MODEL_BODY = ["POST /infer-context", "POST /adapt"]
_OUTCOME = "POST /adaptations/{adaptation_id}/outcome"
_ID, _FIRST_ID = "$response.body#/id", "$response.body#/0/id"

LINKS: list[Link] = [
    *_each("POST /datasets", "201", _DATASET, {"path.name": "$response.body#/name"}),
    *_each("GET /datasets", "200", _DATASET, {"path.name": "$response.body#/0/name"}),
    Link("GET /datasets", "200", "POST /jobs", body={"dataset": "$response.body#/0/name"}),
    Link(
        "POST /datasets/{name}/episodes",
        "201",
        "GET /episodes/{episode_id}",
        {"path.episode_id": "$response.body#/ids/0"},
    ),
    Link(
        "POST /datasets/{name}/episodes",
        "201",
        "POST /jobs",
        body={"dataset": "$request.path.name"},
    ),
    Link(
        "GET /datasets/{name}/episodes",
        "200",
        "GET /episodes/{episode_id}",
        {"path.episode_id": "$response.body#/episodes/0/id"},
    ),
    *_each("POST /policies", "201", _POLICY, {"path.policy_id": _ID}),
    *_each("GET /policies", "200", _POLICY, {"path.policy_id": _FIRST_ID}),
    *_each("POST /jobs", "202", _JOB, {"path.job_id": _ID}),
    *_each("GET /jobs", "200", _JOB, {"path.job_id": _FIRST_ID}),
    Link("GET /jobs/{job_id}", "200", "DELETE /jobs/{job_id}", {"path.job_id": _ID}),
    Link(
        "GET /jobs/{job_id}",
        "200",
        "GET /models/{model_id}",
        {"path.model_id": "$response.body#/model"},
    ),
    *_each("GET /models", "200", _MODEL, {"path.model_id": _FIRST_ID}),
    *_each("GET /models/{model_id}", "200", _MODEL[1:], {"path.model_id": _ID}),
    *[Link("GET /models", "200", target, body={"model": _FIRST_ID}) for target in _MODEL_BODY],
    *[Link("GET /models/{model_id}", "200", target, body={"model": _ID}) for target in _MODEL_BODY],
    Link("GET /models", "200", "GET /adaptations", {"query.model": _FIRST_ID}),
    Link(
        "POST /infer-context",
        "200",
        "POST /adapt",
        body={"model": "$response.body#/model", "z_e": "$response.body#/z_e"},
    ),
    Link("POST /adapt", "200", _OUTCOME, {"path.adaptation_id": "$response.body#/adaptation"}),
    Link("GET /adaptations", "200", _OUTCOME, {"path.adaptation_id": _FIRST_ID}),
    Link(_OUTCOME, "201", "GET /adaptations", {"query.model": "$response.body#/model"}),
    Link("GET /domains", "200", "GET /domains/{name}", {"path.name": "$response.body#/0/name"}),
]


def _operation(schema: dict[str, Any], label: str) -> dict[str, Any]:
    method, path = label.split(" ", 1)
    return schema["paths"][path][method.lower()]


def add_links(schema: dict[str, Any], links: list[Link]) -> None:
    """Each link on its source's answer, named after its target (`GetDataset`)."""
    for link in links:
        target = _operation(schema, link.target)
        definition: dict[str, Any] = {"operationId": target["operationId"]}
        if link.parameters:
            definition["parameters"] = link.parameters
        if link.body is not None:
            definition["requestBody"] = link.body
        answer = _operation(schema, link.source)["responses"][link.status]
        named = answer.setdefault("links", {})
        name = target["summary"].replace(" ", "")
        if name in named:
            raise ValueError(f"OpenAPI: two links named {name!r} on {link.source} {link.status}")
        named[name] = definition


def secure_schema(schema: dict[str, Any], settings: Settings) -> None:
    """Declare the bearer scheme, and a 401 answer, on each operation that checks it."""
    if settings.token is None:
        return
    schema.setdefault("components", {}).setdefault("securitySchemes", {})[SCHEME_NAME] = {
        "type": "http",
        "scheme": "bearer",
    }
    for path, operations in schema.get("paths", {}).items():
        for method, operation in operations.items():
            if requires_token(settings, method, path):
                operation["security"] = [{SCHEME_NAME: []}]
                operation.setdefault("responses", {})["401"] = {
                    "description": "a bearer token is required (PANDR_TOKEN is set)",
                    "content": {"application/json": {"schema": ERROR_SCHEMA}},
                }


def install_openapi(app: FastAPI, settings: Settings) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title, version=app.version, description=app.description, routes=app.routes
            )
            hoist_definitions(schema)
            document_errors(schema)
            add_links(schema, LINKS)
            secure_schema(schema, settings)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
