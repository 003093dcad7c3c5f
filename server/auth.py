"""Bearer-token authentication: a global FastAPI dependency (its OpenAPI description is
server/openapi.py's `secure_schema`).

With `PANDR_TOKEN` set, every request that is not a read (any method but GET, HEAD and
OPTIONS: datasets, episodes, policies, jobs, /infer-context, /adapt, outcomes) needs
`Authorization: Bearer <token>`, and reads need it too when `PANDR_READ_REQUIRES_TOKEN`
is on. `/health`, `/ready`, the OpenAPI schema and the docs pages stay open, so probes
and proxies work without the secret. The comparison runs in constant time, and neither
the token nor what a client sent is ever put in a log line or an error message.
"""

from __future__ import annotations

import hmac

from fastapi import HTTPException, Request
from starlette.requests import ClientDisconnect

from server.settings import Settings

READ_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})
OPEN_PATHS = frozenset({"/health", "/ready"})
_CHALLENGE = {"WWW-Authenticate": "Bearer"}


def requires_token(settings: Settings, method: str, path: str) -> bool:
    if settings.token is None or path in OPEN_PATHS:
        return False
    return method.upper() not in READ_METHODS or settings.read_requires_token


def token_matches(expected: str, authorization: str | None) -> bool:
    """True when `authorization` is `Bearer <expected>` (the scheme in any case)."""
    scheme, _, given = (authorization or "").partition(" ")
    # compare_digest on bytes: its time does not depend on where the two first differ.
    matches = hmac.compare_digest(given.strip().encode(), expected.encode())
    return scheme.lower() == "bearer" and matches


async def authorize(request: Request) -> None:
    """Dependency of every route: 401 unless the request may go on."""
    settings: Settings = request.app.state.settings
    token = settings.token  # requires_token is False without one
    if token is None or not requires_token(settings, request.method, request.url.path):
        return
    authorization = request.headers.get("authorization")
    if authorization is not None and token_matches(token.get_secret_value(), authorization):
        return
    await _drain(request)
    detail = (
        "authorization: this request needs an 'Authorization: Bearer <token>' header"
        if authorization is None
        else "authorization: the bearer token is not valid"
    )
    raise HTTPException(401, detail, headers=_CHALLENGE)


async def _drain(request: Request) -> None:
    """Read an unread body to its end (the size limit still applies) and drop it: a
    client still uploading when the 401 goes out would see a reset instead of it."""
    try:
        async for _chunk in request.stream():
            pass
    except (RuntimeError, ClientDisconnect):  # read already (parsed JSON), or client gone
        pass
