"""The request-size limit, enforced on the raw body (Content-Length and a streaming count).

An oversized body is read to its end and dropped before the 413 goes out (up to
DRAIN_FACTOR times the limit): clients like httpx send the whole body before reading
the response, and closing on them mid-upload would turn the 413 into a reset.
"""

from __future__ import annotations

import json

from starlette.exceptions import HTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

DRAIN_FACTOR = 16


def too_large_detail(limit: int, what: str) -> str:
    return (
        f"body: the request body exceeds the limit of {limit} bytes ({what}); "
        "split it into smaller requests"
    )


class BodyTooLarge(HTTPException):
    """Raised from `receive` once a body without (or with a false) Content-Length
    outgrows the limit; an HTTPException, so FastAPI's body parsing passes it on."""

    def __init__(self, limit: int) -> None:
        super().__init__(status_code=413, detail=too_large_detail(limit, "counted while reading"))


class BodySizeLimit:
    def __init__(self, app: ASGIApp, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        declared = _content_length(scope)
        if declared is not None and declared > self.max_body_bytes:
            await drain(receive, self.max_body_bytes)
            detail = too_large_detail(self.max_body_bytes, f"Content-Length {declared}")
            await _send_413(send, detail)
            return
        await self.app(scope, _CountingReceive(receive, self.max_body_bytes), send)


async def drain(receive: Receive, limit: int) -> None:
    drained = 0
    while drained <= DRAIN_FACTOR * limit:
        message = await receive()
        if message["type"] != "http.request":
            return
        drained += len(message.get("body", b""))
        if not message.get("more_body", False):
            return


async def _send_413(send: Send, detail: str) -> None:
    payload = json.dumps({"detail": detail}).encode()
    await send(
        {
            "type": "http.response.start",
            "status": 413,
            "headers": [
                (b"content-type", b"application/json"),
                (b"content-length", str(len(payload)).encode()),
            ],
        }
    )
    await send({"type": "http.response.body", "body": payload})


class _CountingReceive:
    def __init__(self, receive: Receive, limit: int) -> None:
        self.receive = receive
        self.limit = limit
        self.seen = 0

    async def __call__(self) -> Message:
        message = await self.receive()
        if message["type"] == "http.request":
            self.seen += len(message.get("body", b""))
            if self.seen > self.limit:
                if message.get("more_body", False):
                    await drain(self.receive, self.limit)
                raise BodyTooLarge(self.limit)
        return message


def _content_length(scope: Scope) -> int | None:
    for name, value in scope["headers"]:
        if name == b"content-length":
            try:
                return int(value)
            except ValueError:
                return None
    return None
