"""`/models`: trained models, their metadata and their safetensors weights."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Query, Request
from fastapi.responses import Response
from sqlalchemy.orm import Session

from server.api.common import RowId
from server.db import get_session
from server.store import models as store
from server.store.files import read_verified
from shared.training_schemas import ModelOut

router = APIRouter(tags=["models"])
SAFETENSORS = "application/vnd.pandr.model+safetensors"


@router.get("/models", response_model=list[ModelOut])
def list_models(
    domain: str | None = Query(default=None),
    dataset: str | None = Query(default=None),
    algorithm: str | None = Query(default=None),
    session: Session = Depends(get_session),
) -> list[ModelOut]:
    return store.list_models(session, domain, dataset, algorithm)


@router.get("/models/{model_id}", response_model=ModelOut)
def get_model(model_id: RowId, session: Session = Depends(get_session)) -> ModelOut:
    return store.get_model(session, model_id)


@router.get(
    "/models/{model_id}/weights",
    response_class=Response,
    responses={200: {"content": {SAFETENSORS: {}}}},
)
def get_model_weights(
    model_id: RowId, request: Request, session: Session = Depends(get_session)
) -> Response:
    path, digest = store.model_weights_path(
        session, model_id, request.app.state.settings.checkpoints_dir
    )
    data = read_verified(path.parent, path.name, digest)
    return Response(data, media_type=SAFETENSORS, headers={"ETag": f'"{digest}"'})
