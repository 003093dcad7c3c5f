"""Training jobs: submit (with its Idempotency-Key), get, list, cancel. The runner's own
statements (claiming, interrupting) are server/services/jobs.py's."""

from __future__ import annotations

from collections.abc import Callable

from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.db import begin_write
from server.store.datasets import find_dataset
from server.store.errors import Conflict, Invalid
from server.store.idempotency import Answer, Claim, find_answer, write_once
from server.store.tables import (
    UNFINISHED_STATES,
    Dataset,
    Episode,
    Job,
    as_resource,
    find_row,
    utc_now,
)
from shared.training_schemas import JobIn, JobOut


def submit_job(
    session: Session,
    request: JobIn,
    claim: Claim | None = None,
    *,
    check: Callable[[JobIn], None],
) -> Answer:
    """A queued job, answered as 202 with the job; with a claim (an Idempotency-Key), its
    key and answer go in the job's transaction, and a key answered already returns that
    answer (the job as it was then) with nothing queued (server/store/idempotency.py).
    `check` raises Invalid for an algorithm or config learning refuses (the store does not
    import learning: server.api.jobs.check_training)."""
    if claim is not None and (earlier := find_answer(session, claim)) is not None:
        session.rollback()
        return earlier  # a resend: answered before its checks, as it was the first time
    dataset = find_dataset(session, request.dataset)
    check(request)
    if _episode_count(session, dataset.id) == 0:
        raise Invalid(f"dataset: dataset {dataset.name!r} holds no episodes to train on")
    session.commit()  # end the read transaction: a writer must start with BEGIN IMMEDIATE

    def write() -> Answer:
        job = Job(
            dataset_id=dataset.id,
            **request.model_dump(exclude={"dataset"}),
            state="queued",
            progress={},
            losses={},
            cancel_requested=False,
            created=utc_now(),
        )
        session.add(job)
        session.flush()
        return Answer(202, job_out(job, dataset.name).model_dump_json().encode())

    return write_once(session, claim, write)


def _episode_count(session: Session, dataset_id: int) -> int:
    count = select(func.count(Episode.id)).where(Episode.dataset_id == dataset_id)
    return session.execute(count).scalar_one()


def get_job(session: Session, job_id: int) -> JobOut:
    job = find_row(session, Job, job_id, "job")
    return job_out(job, session.get_one(Dataset, job.dataset_id).name)


def list_jobs(session: Session, state: str | None = None) -> list[JobOut]:
    query = select(Job, Dataset.name).join(Dataset, Dataset.id == Job.dataset_id).order_by(Job.id)
    if state is not None:
        query = query.where(Job.state == state)
    return [job_out(job, name, history=False) for job, name in session.execute(query)]


def cancel_job(session: Session, job_id: int) -> JobOut:
    """A queued job is cancelled at once; a running one is asked to stop (its worker obeys)."""
    begin_write(session)
    job = find_row(session, Job, job_id, "job")
    if job.state not in UNFINISHED_STATES:
        raise Conflict(f"job: job {job_id} already finished ({job.state})")
    job.cancel_requested = True
    if job.state == "queued":
        job.state = "cancelled"
        job.finished = utc_now()
    session.commit()
    return job_out(job, session.get_one(Dataset, job.dataset_id).name)


def job_out(job: Job, dataset_name: str, history: bool = True) -> JobOut:
    """The job resource. The worker keeps the loss history in the progress JSON column
    (server.worker.JobContext), so no migration was needed; it is answered as its own
    field, and only for one job (the list would carry up to 600 points per job)."""
    progress = dict(job.progress or {})
    curves = progress.pop("history", None) or {}
    return as_resource(
        JobOut,
        job,
        dataset=dataset_name,
        progress=progress,
        losses=job.losses or {},
        model=job.model_id,
        history=curves if history else None,
    )
