"""`/infer-context`, `/adapt`, `/models/{id}/decoder`, `/models/{id}/value`, `/adaptations`:
the adaptation service.

`/infer-context` and `/adapt` are async routes (JSONBodyRoute, server/api/lean.py: a
shorter request path than FastAPI's general one) that run the whole request (model lookup,
computation, the Adaptation row, JSON encoding) in one go, on the loop when it is short
(`/infer-context`, and `/adapt` up to `inline_adapt_work`) and otherwise in one worker
thread, and send its bytes:
sync routes with a sync session dependency cost five thread hops a request (dependency,
session enter, endpoint, response validation, session exit), each a wake-up that waits
for a core on a loaded machine (docs/api.md, "Serving latency").
"""

from __future__ import annotations

from collections.abc import Awaitable, Callable
from typing import Annotated, Any

import anyio.to_thread
from fastapi import APIRouter, Depends, Request, status
from fastapi.responses import Response
from pydantic import BaseModel
from sqlalchemy.orm import Session

from server.api.common import JSON, QueryInt64, RowId
from server.api.lean import JSONBodyRoute
from server.db import get_session
from server.learning.presets import TrainConfig
from server.services import adaptation
from server.store import adaptations as store
from shared.training_schemas import (
    AdaptationOut,
    AdaptIn,
    AdaptOut,
    InferContextIn,
    InferContextOut,
    OutcomeIn,
)

router = APIRouter(tags=["adaptation"])
DECODER_MEDIA_TYPE = "application/vnd.pandr.decoder+safetensors"
VALUE_MEDIA_TYPE = "application/vnd.pandr.value+safetensors"
Endpoint = Callable[..., Awaitable[Response]]


def adaptation_service(request: Request) -> adaptation.AdaptationService:
    return request.app.state.adaptation_service


Service = Annotated[adaptation.AdaptationService, Depends(adaptation_service)]


async def _serve(
    service: Callable[[Any], adaptation.Served],
    body: InferContextIn | AdaptIn,
    inline: bool,
    observe: Callable[[float], None] | None = None,
) -> Response:
    """`service(body)` on the loop (`inline`) or in one worker thread; its bytes are the
    answer (already the response model's JSON, so FastAPI does not validate it again),
    its timings go in a Server-Timing header, and the computation's seconds to `observe`
    (a metric). Inline saves the hand-over to a thread, which on a busy machine waits for
    a core; only requests known to be short run inline."""
    served = service(body) if inline else await anyio.to_thread.run_sync(service, body)
    if observe is not None:
        observe(served.compute_s)
    return Response(
        served.content, media_type=JSON, headers={"Server-Timing": served.server_timing()}
    )


def adapt_work(body: AdaptIn) -> int:
    """Gradient-ascent work of a request: steps x starts x initial states (the presets'
    defaults where the request leaves them to the model)."""
    starts = body.starts if body.starts is not None else TrainConfig.adapt_starts
    steps = body.steps if body.steps is not None else TrainConfig.adapt_steps
    return steps * starts * max(1, len(body.initial_states))


def _json_post(path: str, response_model: type[BaseModel]) -> Callable[[Endpoint], Endpoint]:
    """@router.post, served through JSONBodyRoute's shorter request path."""

    def register(endpoint: Endpoint) -> Endpoint:
        router.add_api_route(
            path,
            endpoint,
            methods=["POST"],
            response_model=response_model,
            route_class_override=JSONBodyRoute,
        )
        return endpoint

    return register


@_json_post("/infer-context", response_model=InferContextOut)
async def infer_context(body: InferContextIn, request: Request) -> Response:
    # One set-encoder pass over at most MAX_CONTEXT_STEPS transitions: about a millisecond.
    return await _serve(adaptation_service(request).infer_context_json, body, inline=True)


@_json_post("/adapt", response_model=AdaptOut)
async def adapt(body: AdaptIn, request: Request) -> Response:
    state = request.app.state
    limit = state.settings.inline_adapt_work
    return await _serve(
        adaptation_service(request).adapt_json,
        body,
        inline=limit > 0 and adapt_work(body) <= limit,
        observe=state.metrics.adapt_compute_seconds.observe,
    )


@router.get(
    "/models/{model_id}/decoder",
    response_class=Response,
    responses={200: {"content": {DECODER_MEDIA_TYPE: {}}}},
)
def get_decoder(model_id: RowId, service: Service) -> Response:
    return Response(service.decoder_file(model_id), media_type=DECODER_MEDIA_TYPE)


@router.get(
    "/models/{model_id}/value",
    response_class=Response,
    responses={
        200: {"content": {VALUE_MEDIA_TYPE: {}}},
        409: {"description": "the model's value is quadratic (pdvf): no value file"},
    },
)
def get_value(model_id: RowId, service: Service) -> Response:
    return Response(service.value_file(model_id), media_type=VALUE_MEDIA_TYPE)


@router.post(
    "/adaptations/{adaptation_id}/outcome",
    response_model=AdaptationOut,
    status_code=status.HTTP_201_CREATED,
)
def record_outcome(
    adaptation_id: RowId, body: OutcomeIn, session: Session = Depends(get_session)
) -> AdaptationOut:
    return store.record_outcome(session, adaptation_id, body)


@router.get("/adaptations", response_model=list[AdaptationOut])
def list_adaptations(
    model: QueryInt64 = None, session: Session = Depends(get_session)
) -> list[AdaptationOut]:
    return store.list_adaptations(session, model)
