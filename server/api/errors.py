"""Error answers: every 4xx carries `detail`, a message that starts with the field."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exception_handlers import http_exception_handler
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from sqlalchemy.exc import OperationalError
from starlette.exceptions import HTTPException as StarletteHTTPException

from server.store.errors import StoreError
from shared.codec import CodecError

_LOCATION_KINDS = {"body", "query", "path", "header", "cookie"}
MAX_LISTED_ERRORS = 5
ERROR_SCHEMA = {
    "type": "object",
    "title": "Error",
    "required": ["detail"],
    "properties": {"detail": {"type": "string"}},
}
"""The body of every error answer, as the OpenAPI schema documents it."""


def field_path(location: Sequence[Any]) -> str:
    """('body', 'episodes', 0, 'observations', 3) -> 'episodes[0].observations[3]'."""
    parts = list(location)
    if parts and parts[0] in _LOCATION_KINDS:
        parts = parts[1:]
    path = ""
    for part in parts:
        path += f"[{part}]" if isinstance(part, int) else (f".{part}" if path else str(part))
    return path or "body"


def describe_validation_errors(errors: Sequence[Mapping[str, Any]]) -> str:
    described = []
    for error in errors[:MAX_LISTED_ERRORS]:
        location = error.get("loc", ())
        if error.get("type") == "json_invalid":
            location = ("body",)
        described.append(f"{field_path(location)}: {error.get('msg', 'invalid')}")
    more = len(errors) - MAX_LISTED_ERRORS
    return "; ".join(described) + (f"; and {more} more" if more > 0 else "")


def install_error_handlers(app: FastAPI) -> None:
    @app.exception_handler(StoreError)
    async def _store_error(_request: Request, error: StoreError) -> JSONResponse:
        return JSONResponse(status_code=error.status_code, content={"detail": str(error)})

    @app.exception_handler(CodecError)
    async def _codec_error(_request: Request, error: CodecError) -> JSONResponse:
        return JSONResponse(status_code=422, content={"detail": str(error)})

    @app.exception_handler(OperationalError)
    async def _database_error(_request: Request, error: OperationalError) -> JSONResponse:
        # e.g. "database is locked" after the busy timeout, or a full disk: retryable
        return JSONResponse(
            status_code=503,
            headers={"Retry-After": "1"},
            content={"detail": f"database: {error.orig}"},
        )

    @app.exception_handler(StarletteHTTPException)
    async def _http_error(request: Request, error: StarletteHTTPException) -> Response:
        # FastAPI answers 400 "There was an error parsing the body" when json.loads fails
        # with anything but a JSONDecodeError; name the problem, as for malformed JSON.
        cause = error.__cause__
        if error.status_code == 400 and isinstance(cause, RecursionError | UnicodeDecodeError):
            problem = (
                "nested too deeply to parse"
                if isinstance(cause, RecursionError)
                else "not valid UTF-8"
            )
            return JSONResponse(status_code=422, content={"detail": f"body: {problem}"})
        return await http_exception_handler(request, error)

    @app.exception_handler(OverflowError)
    async def _integer_out_of_range(_request: Request, _error: OverflowError) -> JSONResponse:
        # SQLite stores 64-bit integers: a larger id, seed or offset cannot match anything
        return JSONResponse(
            status_code=422,
            content={"detail": "integer: a number in the request is outside -2**63 .. 2**63-1"},
        )

    @app.exception_handler(RequestValidationError)
    async def _validation_error(_request: Request, error: RequestValidationError) -> JSONResponse:
        return JSONResponse(
            status_code=422, content={"detail": describe_validation_errors(error.errors())}
        )
