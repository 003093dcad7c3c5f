"""`/jobs`: training jobs, run by worker processes outside the request path."""

from __future__ import annotations

from fastapi import APIRouter, Depends, Query, Request, status
from sqlalchemy.orm import Session

from server.db import get_session
from server.store import training_queries
from shared.training_schemas import JobIn, JobOut, JobState

router = APIRouter(tags=["jobs"])


@router.post("/jobs", status_code=status.HTTP_202_ACCEPTED, response_model=JobOut)
def submit_job(body: JobIn, request: Request, session: Session = Depends(get_session)) -> JobOut:
    job = training_queries.submit_job(session, body)
    request.app.state.job_runner.notify()
    return job


@router.get("/jobs", response_model=list[JobOut])
def list_jobs(state: JobState | None = Query(default=None),
              session: Session = Depends(get_session)) -> list[JobOut]:
    return training_queries.list_jobs(session, state)


@router.get("/jobs/{job_id}", response_model=JobOut)
def get_job(job_id: int, session: Session = Depends(get_session)) -> JobOut:
    return training_queries.get_job(session, job_id)


@router.delete("/jobs/{job_id}", response_model=JobOut)
def cancel_job(job_id: int, session: Session = Depends(get_session)) -> JobOut:
    return training_queries.cancel_job(session, job_id)
