"""Helpers the routers share: content-type checks, the raw body, the Idempotency-Key
header and answers stored under it."""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated

from fastapi import Depends, Header, HTTPException, Path, Query, Request, Response

from server.store import idempotency
from shared.schemas import INT64_MAX, INT64_MIN

JSON = "application/json"
REPLAYED_HEADER = "Idempotent-Replayed"
# Integers in a path or query are looked up in the store, whose integers are 64-bit: one
# outside that range is refused (422); an unknown one in range is a 404 or an empty list.
RowId = Annotated[int, Path(ge=INT64_MIN, le=INT64_MAX)]
QueryInt64 = Annotated[int | None, Query(ge=INT64_MIN, le=INT64_MAX)]


def media_type(request: Request) -> str:
    return request.headers.get("content-type", "").split(";")[0].strip().lower()


def require_json(request: Request) -> None:
    """Dependency: 415 unless the body is declared as JSON."""
    got = media_type(request)
    if got != JSON:
        raise HTTPException(415, f"content-type: expected {JSON}, got {got or 'none'!r}")


async def raw_body(request: Request) -> bytes:
    """Dependency: the whole body (the size limit applies while it streams in)."""
    return await request.body()


def idempotency_key(
    key: str | None = Header(
        default=None,
        alias=idempotency.HEADER,
        min_length=1,
        max_length=idempotency.MAX_KEY_LENGTH,
        pattern=idempotency.KEY_PATTERN,
        description="A new random key per request (a uuid4), kept when the request is resent: "
        "a resend with the key and the same body gets the first answer back and "
        "stores nothing again; with another body it is refused (422).",
    ),
) -> str | None:
    """Dependency: the request's Idempotency-Key, None without one."""
    return key


def idempotency_claim(
    route: str, target_param: str | None = None
) -> Callable[..., Awaitable[idempotency.Claim | None]]:
    """Dependency factory: the request's claim on `route` (None without an Idempotency-Key),
    over its whole body and, where named, the path parameter it targets."""

    async def claim(
        request: Request,
        body: bytes = Depends(raw_body),
        key: str | None = Depends(idempotency_key),
    ) -> idempotency.Claim | None:
        target = request.path_params[target_param] if target_param else None
        return idempotency.Claim.of(key, route, target, body)

    return claim


def stored_answer_response(request: Request, answer: idempotency.Answer, route: str) -> Response:
    """The answer as sent the first time; a replay says so in a header (and counts)."""
    headers = {}
    if answer.replayed:
        headers[REPLAYED_HEADER] = "true"
        request.app.state.metrics.idempotent_replays.labels(route).inc()
    return Response(answer.content, status_code=answer.status, media_type=JSON, headers=headers)
