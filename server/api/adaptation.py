"""`/infer-context`, `/adapt`, `/models/{id}/decoder`, `/adaptations`: the adaptation service."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Query, Request, status
from fastapi.responses import Response
from sqlalchemy.orm import Session

from server import inference
from server.db import get_session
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


def model_cache(request: Request) -> inference.ModelCache:
    return request.app.state.model_cache


@router.post("/infer-context", response_model=InferContextOut)
def infer_context(body: InferContextIn, session: Session = Depends(get_session),
                  cache: inference.ModelCache = Depends(model_cache)) -> InferContextOut:
    return inference.infer_context(session, cache, body)


@router.post("/adapt", response_model=AdaptOut)
def adapt(body: AdaptIn, session: Session = Depends(get_session),
          cache: inference.ModelCache = Depends(model_cache)) -> AdaptOut:
    return inference.adapt(session, cache, body)


@router.get("/models/{model_id}/decoder", response_class=Response,
            responses={200: {"content": {DECODER_MEDIA_TYPE: {}}}})
def get_decoder(model_id: int, session: Session = Depends(get_session),
                cache: inference.ModelCache = Depends(model_cache)) -> Response:
    return Response(inference.decoder_file(session, cache, model_id),
                    media_type=DECODER_MEDIA_TYPE)


@router.post("/adaptations/{adaptation_id}/outcome", response_model=AdaptationOut,
             status_code=status.HTTP_201_CREATED)
def record_outcome(adaptation_id: int, body: OutcomeIn,
                   session: Session = Depends(get_session)) -> AdaptationOut:
    return inference.record_outcome(session, adaptation_id, body)


@router.get("/adaptations", response_model=list[AdaptationOut])
def list_adaptations(model: int | None = Query(default=None),
                     session: Session = Depends(get_session)) -> list[AdaptationOut]:
    return inference.list_adaptations(session, model)
