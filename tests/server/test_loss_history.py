"""A job's loss history: bounded per stage, in step order, evenly thinned, the latest report
last; kept by the worker in the job's progress JSON and answered as the job's `history`."""

from __future__ import annotations

import pytest
from sqlalchemy.orm import Session

from server.db import make_engine, make_sessionmaker
from server.schema import upgrade
from server.store.jobs import get_job, job_out, list_jobs
from server.store.tables import Dataset, Job, utc_now
from server.worker import JobContext, LossHistory
from shared.training_schemas import HISTORY_POINTS, JobOut


def feed(history: LossHistory, stage: str, reports: int, every: int = 10) -> None:
    for k in range(1, reports + 1):
        history.add(stage, k * every, {"loss": 1.0 / k, "other": float(k)})


@pytest.mark.parametrize("reports", [1, 2, 199, 200, 201, 399, 400, 1000, 5003])
def test_the_history_is_bounded_ordered_and_ends_with_the_latest_report(reports: int) -> None:
    history = LossHistory()
    feed(history, "representation", reports)
    points = history.to_json()["representation"]
    steps = [point["step"] for point in points]
    assert len(points) <= HISTORY_POINTS
    assert len(points) == reports if reports < HISTORY_POINTS else len(points) >= 100
    assert steps == sorted(set(steps)), "strictly increasing steps"
    assert steps[0] == 10 and steps[-1] == 10 * reports
    assert points[-1]["losses"] == {"loss": 1.0 / reports, "other": float(reports)}
    gaps = {b - a for a, b in zip(steps[:-1], steps[1:-1], strict=False)} or {10}
    assert len(gaps) == 1, f"evenly spaced but for the last point: {sorted(gaps)}"


def test_stages_are_thinned_independently() -> None:
    history = LossHistory(limit=20)
    feed(history, "representation", 500)
    feed(history, "value", 7, every=1)
    curves = history.to_json()
    assert list(curves) == ["representation", "value"]
    assert 10 <= len(curves["representation"]) <= 20
    assert [p["step"] for p in curves["value"]] == list(range(1, 8))


def test_the_list_leaves_the_history_out_and_progress_keeps_its_shape() -> None:
    curves = {"value": [{"step": 5, "losses": {"value_loss": 0.5}}]}
    job = Job(
        id=3,
        state="running",
        algorithm="pandr",
        seed=0,
        preset="smoke",
        config={},
        progress={"stage": "value", "step": 5, "total": 30, "fraction": 0.9, "history": curves},
        losses={"value": {"value_loss": 0.5}},
        created=utc_now(),
    )
    one = job_out(job, "ds")
    assert one.progress == {"stage": "value", "step": 5, "total": 30, "fraction": 0.9}
    assert one.model_dump()["history"] == curves
    assert job_out(job, "ds", history=False).history is None
    assert (
        job_out(
            Job(
                id=4,
                state="queued",
                algorithm="pandr",
                seed=0,
                preset="smoke",
                config={},
                progress={},
                losses={},
                created=utc_now(),
            ),
            "ds",
        ).history
        == {}
    )
    JobOut.model_validate_json(one.model_dump_json())


def test_the_worker_writes_the_bounded_history_into_the_job(database_url: str) -> None:
    """JobContext, as the worker uses it, on the test's backend: 1500 reports (throttled
    writes; the last one, fraction 1, is always written) leave at most HISTORY_POINTS
    points per stage in the row, answered by GET /jobs/{id}'s query."""
    upgrade(database_url)
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    try:
        with Session(engine) as session:
            dataset = Dataset(name="curves", domain="spaceship-charge")
            session.add(dataset)
            session.flush()
            job = Job(
                dataset_id=dataset.id,
                algorithm="pandr",
                seed=0,
                preset="smoke",
                config={},
                state="running",
                progress={},
                losses={},
                created=utc_now(),
            )
            session.add(job)
            session.commit()
            job_id = job.id
        context = JobContext(sessions, job_id, parent_pid=0)
        totals = {"representation": 500, "value": 1000}
        done = 0
        for stage, total in totals.items():
            for step in range(1, total + 1):
                done += 1
                context.progress(
                    {
                        "stage": stage,
                        "step": step,
                        "total": total,
                        "fraction": done / sum(totals.values()),
                        "losses": {"loss": 1.0 / step},
                    }
                )
        with sessions() as session:
            answer = get_job(session, job_id)
            listed = list_jobs(session)
    finally:
        engine.dispose()
    assert answer.progress == {"stage": "value", "step": 1000, "total": 1000, "fraction": 1.0}
    assert set(answer.history) == set(totals)
    for stage, total in totals.items():
        steps = [point.step for point in answer.history[stage]]
        assert len(steps) <= HISTORY_POINTS
        assert steps == sorted(set(steps)) and steps[0] == 1 and steps[-1] == total
    assert answer.history["value"][-1].losses == {"loss": 1.0 / 1000}
    assert [job.history for job in listed] == [None]
