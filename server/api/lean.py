"""A shorter request path for the adaptation service's two hot POSTs.

`JSONBodyRoute` is an APIRoute (the same OpenAPI operation: body model, answers,
security) whose handler checks the token, reads the body once, validates it with the
body model's own JSON parser and calls the endpoint as `endpoint(body, request)`. It
skips FastAPI's general request handler: the content-type parsed through
`email.message`, JSON decoded to Python objects then validated, dependency solving,
endpoint-context and telemetry hooks, which cost a measurable share of a short `/adapt`
(docs/api.md, "Serving latency").

It serves endpoints `async def f(body: Model, request: Request) -> Response` with no
dependencies of their own; the app's one global dependency, `authorize`, it runs itself
(tests/server/api/test_api_lean.py holds the app to that).
"""

from __future__ import annotations

from collections.abc import Callable, Coroutine
from typing import Any

from fastapi import HTTPException, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.routing import APIRoute
from pydantic import BaseModel, ValidationError

from server.api.common import JSON, media_type
from server.auth import authorize


class JSONBodyRoute(APIRoute):
    def get_route_handler(self) -> Callable[[Request], Coroutine[Any, Any, Response]]:
        if self.dependencies:
            raise TypeError(f"{self.path}: JSONBodyRoute runs no dependencies of its own")
        body_model = self._body_model()
        endpoint = self.endpoint

        async def handle(request: Request) -> Response:
            await authorize(request)
            got = media_type(request)
            if got != JSON:
                raise HTTPException(415, f"content-type: expected {JSON}, got {got or 'none'!r}")
            try:
                body = body_model.model_validate_json(await request.body())
            except ValidationError as error:
                raise RequestValidationError(error.errors(include_url=False)) from error
            return await endpoint(body, request)

        return handle

    def _body_model(self) -> type[BaseModel]:
        params = self.dependant.body_params
        body = params[0].field_info.annotation if len(params) == 1 else None
        if not (isinstance(body, type) and issubclass(body, BaseModel)):
            raise TypeError(f"{self.path}: JSONBodyRoute needs one pydantic body parameter")
        return body
