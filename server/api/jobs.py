"""`/jobs`: training jobs, run by worker processes outside the request path."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Query, Request, Response, status
from sqlalchemy.orm import Session

from server.api.common import RowId, idempotency_claim, stored_answer_response
from server.db import get_session
from server.store import idempotency
from server.store import jobs as store
from server.store.errors import Invalid
from shared.training_schemas import JobIn, JobOut, JobState

router = APIRouter(tags=["jobs"])
# over the raw body FastAPI parses into JobIn (read once, kept by the request)
_claim = idempotency_claim(idempotency.JOBS_ROUTE)


def check_training(request: JobIn) -> None:
    """The job's algorithm, preset and config are ones learning accepts, else Invalid
    naming the field (server.store.jobs.submit_job calls it after the dataset's check)."""
    # learning is imported here so that the routes' import stays light
    from server.learning.algorithms import get_algorithm
    from server.learning.presets import make_config

    try:
        get_algorithm(request.algorithm)
    except ValueError as error:
        raise Invalid(str(error)) from None
    try:
        make_config(request.preset, request.config)
    except ValueError as error:
        field = "preset" if "preset" in str(error) else "config"
        raise Invalid(f"{field}: {error}") from None


@router.post("/jobs", status_code=status.HTTP_202_ACCEPTED, response_model=JobOut)
def submit_job(
    body: JobIn,
    request: Request,
    claim: idempotency.Claim | None = Depends(_claim),
    session: Session = Depends(get_session),
) -> Response:
    answer = store.submit_job(session, body, claim, check=check_training)
    if not answer.replayed:
        request.app.state.job_runner.notify()
    return stored_answer_response(request, answer, idempotency.JOBS_ROUTE)


@router.get("/jobs", response_model=list[JobOut])
def list_jobs(
    state: JobState | None = Query(default=None), session: Session = Depends(get_session)
) -> list[JobOut]:
    return store.list_jobs(session, state)


@router.get("/jobs/{job_id}", response_model=JobOut)
def get_job(job_id: RowId, session: Session = Depends(get_session)) -> JobOut:
    return store.get_job(session, job_id)


@router.delete("/jobs/{job_id}", response_model=JobOut)
def cancel_job(job_id: RowId, session: Session = Depends(get_session)) -> JobOut:
    return store.cancel_job(session, job_id)
