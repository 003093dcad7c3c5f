"""The OpenAPI schema as the server really answers: error bodies and bearer security.

FastAPI documents its own 422 body (a list of error objects); pandr answers every error
as `{"detail": "<field>: <problem>"}` (server/api/errors.py), so the schema says that,
for 422 and, as the `default` answer, for every other error status an operation may give
(401, 404, 409, 413, 415, 503). Operations that check the token say so (server/auth.py).
A body schema given by hand (`openapi_extra`, from pydantic) brings its own `$defs`,
which the document's `#/$defs/...` cannot reach: they move to the components.
"""

from __future__ import annotations

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi

from server.api.errors import ERROR_SCHEMA
from server.auth import secure_schema
from server.settings import Settings

VALIDATION_ERROR = "HTTPValidationError"
COMPONENTS_REF = "#/components/schemas/"
LOCAL_REF = "#/$defs/"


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


def install_openapi(app: FastAPI, settings: Settings) -> None:
    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = get_openapi(
                title=app.title, version=app.version, description=app.description, routes=app.routes
            )
            hoist_definitions(schema)
            document_errors(schema)
            secure_schema(schema, settings)
            app.openapi_schema = schema
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]
