"""Helpers the routers share: content-type checks and the raw body."""

from __future__ import annotations

from fastapi import HTTPException, Request

JSON = "application/json"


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
