"""`GET /metrics`: this process's metrics in the Prometheus text format (server/metrics.py).

A read: open unless `PANDR_READ_REQUIRES_TOKEN` closes reads, then it needs the token like
every other GET (a Prometheus scrape job sends it with `authorization: {credentials: ...}`).
"""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import Response

router = APIRouter(tags=["metrics"])


@router.get(
    "/metrics",
    response_class=Response,
    responses={
        200: {
            "description": "Prometheus text format (OpenMetrics when the "
            "Accept header asks for it)",
            "content": {
                "text/plain": {"schema": {"type": "string"}},
                "application/openmetrics-text": {"schema": {"type": "string"}},
            },
        }
    },
)
def metrics(request: Request) -> Response:
    content, content_type = request.app.state.metrics.exposition(request.headers.get("accept"))
    return Response(content, media_type=content_type)
