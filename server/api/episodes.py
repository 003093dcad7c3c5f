"""Episodes: post a batch (JSON or the binary format), list metadata, get one."""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, HTTPException, Query, Request, Response
from fastapi.responses import JSONResponse
from pydantic import ValidationError
from sqlalchemy.orm import Session

from server.api.common import (
    JSON,
    QueryInt64,
    RowId,
    idempotency_claim,
    media_type,
    raw_body,
    stored_answer_response,
)
from server.api.errors import describe_validation_errors
from server.db import get_session
from server.store import episodes as store
from server.store import idempotency, ingest
from server.store.errors import Invalid
from shared.codec import CONTENT_TYPE, EpisodeBatch, decode_batch, encode_episodes
from shared.schemas import INT64_MAX, EpisodeBatchIn, EpisodeIds, EpisodeOut, EpisodePage

router = APIRouter(tags=["episodes"])
_claim = idempotency_claim(idempotency.EPISODES_ROUTE, "name")
_BODY_DOC = {
    "requestBody": {
        "required": True,
        "content": {
            JSON: {"schema": EpisodeBatchIn.model_json_schema()},
            CONTENT_TYPE: {"schema": {"type": "string", "format": "binary"}},
        },
    }
}


@router.post(
    "/datasets/{name}/episodes",
    status_code=201,
    openapi_extra=_BODY_DOC,
    response_model=EpisodeIds,
    responses={
        413: {"description": "body over the limit"},
        415: {"description": "neither JSON nor the binary format"},
    },
)
def post_episodes(
    name: str,
    request: Request,
    body: bytes = Depends(raw_body),
    claim: idempotency.Claim | None = Depends(_claim),
    session: Session = Depends(get_session),
) -> Response:
    answer = idempotency.find_answer(session, claim) if claim is not None else None
    if answer is None:  # a resend is answered before its body is even parsed
        content_type = media_type(request)
        episodes = parse_episodes(content_type, body)
        answer = ingest.store_batch(session, name, episodes, claim)
        if not answer.replayed:
            count_ingested(request, content_type, len(episodes), len(body))
    return stored_answer_response(request, answer, idempotency.EPISODES_ROUTE)


def count_ingested(request: Request, content_type: str, episodes: int, body_bytes: int) -> None:
    metrics = request.app.state.metrics
    body_format = "binary" if content_type == CONTENT_TYPE else "json"
    metrics.episodes_ingested.labels(body_format).inc(episodes)
    metrics.bytes_ingested.labels(body_format).inc(body_bytes)


def parse_episodes(content_type: str, body: bytes) -> EpisodeBatch | list[dict[str, Any]]:
    if content_type == CONTENT_TYPE:
        return decode_batch(body)  # CodecError -> 422
    if content_type == JSON:
        try:
            parsed = EpisodeBatchIn.model_validate_json(body)
        except ValidationError as error:
            raise Invalid(describe_validation_errors(error.errors())) from None
        return [dict(episode) for episode in parsed.episodes]
    raise HTTPException(
        415, f"content-type: expected {JSON} or {CONTENT_TYPE}, got {content_type or 'none'!r}"
    )


@router.get("/datasets/{name}/episodes")
def list_episodes(
    name: str,
    variant: QueryInt64 = None,
    policy: QueryInt64 = None,
    limit: Annotated[
        int | None, Query(ge=0, le=store.MAX_PAGE, description=f"default {store.DEFAULT_PAGE}")
    ] = None,
    offset: Annotated[int | None, Query(ge=0, le=INT64_MAX)] = None,
    session: Session = Depends(get_session),
) -> EpisodePage:
    return store.list_episodes(session, name, variant, policy, limit, offset)


@router.get(
    "/episodes/{episode_id}",
    response_model=EpisodeOut,
    responses={
        200: {
            "content": {CONTENT_TYPE: {}},
            "description": f"JSON, or {CONTENT_TYPE} when Accept asks",
        }
    },
)
def get_episode(
    episode_id: RowId, request: Request, session: Session = Depends(get_session)
) -> Response:
    stored = store.get_episode(session, episode_id)
    if CONTENT_TYPE in request.headers.get("accept", ""):
        return Response(encode_episodes([stored.episode_dict()]), media_type=CONTENT_TYPE)
    meta = stored.meta
    return JSONResponse(
        {
            "id": meta.id,
            "dataset": meta.dataset,
            "variant": meta.variant,
            "params": meta.params,
            "policy": meta.policy,
            "seed": meta.seed,
            "length": meta.length,
            "return": meta.return_,
            "observations": stored.observations.tolist(),
            "actions": stored.actions.tolist(),
            "rewards": stored.rewards.tolist(),
            "terminated": meta.terminated,
            "truncated": meta.truncated,
        }
    )
