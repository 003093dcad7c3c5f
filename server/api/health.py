"""`GET /health` (the process is up) and `GET /ready` (database reachable, schema at head)."""

from __future__ import annotations

from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from server.schema import SchemaTooNewError, schema_status
from shared.schemas import Health, Ready

router = APIRouter(tags=["health"])


@router.get("/health")
def health() -> Health:
    return Health(status="ok")


@router.get(
    "/ready",
    response_model=Ready,
    responses={503: {"description": "not ready; `detail` says why"}},
)
def ready(request: Request) -> Ready | JSONResponse:
    try:
        status = schema_status(request.app.state.engine, request.app.state.scripts)
    except SchemaTooNewError as error:
        return JSONResponse(status_code=503, content={"detail": f"schema: {error}"})
    except Exception as error:  # any failure to reach the database means not ready
        return JSONResponse(status_code=503, content={"detail": f"database: {error}"})
    if not status.at_head:
        return JSONResponse(
            status_code=503,
            content={
                "detail": f"schema: at revision {status.current!r}, head is {status.head!r}; "
                "run `server migrate`"
            },
        )
    return Ready(status="ready", schema_revision=status.current, head_revision=status.head)
