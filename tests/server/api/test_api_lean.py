"""JSONBodyRoute (server/api/lean.py) serves only what it can serve faithfully: the app's
global dependencies must be the `authorize` it runs itself, and its endpoints take one
pydantic body and declare no dependencies of their own."""

from __future__ import annotations

from pathlib import Path

import pytest
from fastapi import APIRouter, Depends, Request, Response

from server.api import adaptation
from server.api.lean import JSONBodyRoute
from server.app import create_app
from server.auth import authorize
from server.settings import Settings
from shared.training_schemas import AdaptIn, AdaptOut


def test_the_apps_global_dependencies_are_the_one_the_lean_route_runs(tmp_path: Path) -> None:
    app = create_app(Settings(data_dir=tmp_path))
    assert [d.dependency for d in app.router.dependencies] == [authorize]


def test_the_adaptation_posts_take_the_lean_route_and_keep_their_openapi(
    tmp_path: Path,
) -> None:
    lean = {route.path for route in adaptation.router.routes if isinstance(route, JSONBodyRoute)}
    assert lean == {"/adapt", "/infer-context"}
    schema = create_app(Settings(data_dir=tmp_path)).openapi()
    for path, model in (("/adapt", "AdaptIn"), ("/infer-context", "InferContextIn")):
        body = schema["paths"][path]["post"]["requestBody"]
        assert body["content"]["application/json"]["schema"] == {
            "$ref": f"#/components/schemas/{model}"
        }


def test_endpoints_it_cannot_serve_faithfully_are_refused() -> None:
    router = APIRouter(route_class=JSONBodyRoute)

    async def no_body(request: Request) -> Response:
        return Response()

    async def with_dependency(body: AdaptIn, request: Request) -> Response:
        return Response()

    with pytest.raises(TypeError, match="one pydantic body"):
        router.add_api_route("/a", no_body, methods=["POST"])
    with pytest.raises(TypeError, match="no dependencies"):
        router.add_api_route(
            "/b",
            with_dependency,
            methods=["POST"],
            response_model=AdaptOut,
            dependencies=[Depends(authorize)],
        )
