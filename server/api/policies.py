"""Collector policies: upload (JSON, weights base64), list, get, download weights."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Response
from sqlalchemy.orm import Session

from server.api.common import RowId, require_json
from server.db import get_session
from server.store import policies as store
from shared.schemas import PolicyCreated, PolicyIn, PolicyOut

router = APIRouter(tags=["policies"])
SAFETENSORS = "application/octet-stream"


@router.post("/policies", status_code=201, dependencies=[Depends(require_json)])
def create_policy(request: PolicyIn, session: Session = Depends(get_session)) -> PolicyCreated:
    return PolicyCreated(id=store.create_policy(session, request))


@router.get("/policies")
def list_policies(
    domain: str | None = None, session: Session = Depends(get_session)
) -> list[PolicyOut]:
    return store.list_policies(session, domain)


@router.get("/policies/{policy_id}")
def get_policy(policy_id: RowId, session: Session = Depends(get_session)) -> PolicyOut:
    return store.get_policy(session, policy_id)


@router.get(
    "/policies/{policy_id}/weights",
    response_class=Response,
    responses={200: {"content": {SAFETENSORS: {}}, "description": "safetensors bytes"}},
)
def get_policy_weights(policy_id: RowId, session: Session = Depends(get_session)) -> Response:
    return Response(store.get_policy_weights(session, policy_id), media_type=SAFETENSORS)
