"""Idempotency keys in the store, on both backends: resends with one key store one batch
(or one job), however they race; the key and the batch commit together or not at all."""

from __future__ import annotations

import json
import threading
import time
import uuid
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from threading import Barrier

import numpy as np
import pytest
from sqlalchemy import func, select, text
from sqlalchemy.orm import Session, sessionmaker

from server.api.jobs import check_training
from server.db import begin_write, make_engine, make_sessionmaker
from server.schema import upgrade
from server.store import idempotency, ingest, jobs
from server.store.datasets import create_dataset
from server.store.errors import Invalid
from server.store.idempotency import Answer, Claim, write_once
from server.store.tables import Episode, IdempotencyKey, Job
from shared.codec import encode_episodes
from shared.schemas import DatasetIn
from shared.training_schemas import JobIn
from tests.server.store_helpers import DOMAIN, episode

RACERS = 6
LOCK_WAITS = text(
    "SELECT count(*) FROM pg_stat_activity "
    "WHERE datname = current_database() AND wait_event_type = 'Lock'"
)


@pytest.fixture
def sessions(database_url: str) -> Iterator[sessionmaker[Session]]:
    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with make_sessionmaker(engine)() as session:
            create_dataset(session, DatasetIn(name="d", domain=DOMAIN))
        yield make_sessionmaker(engine)
    finally:
        engine.dispose()


def batch(seed: int, count: int = 3) -> list[dict]:
    rng = np.random.default_rng(seed)
    return [episode(rng, 4) for _ in range(count)]


def claim_for(episodes: list[dict], key: str, dataset: str = "d") -> Claim:
    return Claim.of(key, idempotency.EPISODES_ROUTE, dataset, encode_episodes(episodes))


def counts(sessions: sessionmaker[Session]) -> tuple[int, int]:
    """(episodes, idempotency keys) in the store."""
    with sessions() as session:
        return (
            session.scalar(select(func.count(Episode.id))),
            session.scalar(select(func.count(IdempotencyKey.id))),
        )


def test_a_resend_gets_the_first_answer_and_stores_nothing(sessions) -> None:
    sent = batch(0)
    claim = claim_for(sent, str(uuid.uuid4()))
    with sessions() as session:
        first = ingest.store_batch(session, "d", sent, claim)
    assert first.status == 201 and not first.replayed
    ids = json.loads(first.content)["ids"]
    assert len(ids) == 3 and counts(sessions) == (3, 1)
    with sessions() as session:
        again = ingest.store_batch(session, "d", sent, claim)
    assert again == Answer(201, first.content, replayed=True)
    assert counts(sessions) == (3, 1)
    with sessions() as session:
        assert idempotency.find_answer(session, claim) == again


def test_the_key_with_another_body_route_or_dataset_is_refused(sessions) -> None:
    sent = batch(1)
    key = str(uuid.uuid4())
    with sessions() as session:
        ingest.store_batch(session, "d", sent, claim_for(sent, key))
        create_dataset(session, DatasetIn(name="e", domain=DOMAIN))
    other = batch(2)
    with (
        sessions() as session,
        pytest.raises(Invalid, match="^Idempotency-Key: .*another request body"),
    ):
        ingest.store_batch(session, "d", other, claim_for(other, key))
    with sessions() as session, pytest.raises(Invalid, match="^Idempotency-Key: .*dataset 'd'"):
        ingest.store_batch(session, "e", sent, claim_for(sent, key, dataset="e"))
    jobs_claim = Claim(key, idempotency.JOBS_ROUTE, None, "0" * 64)
    with sessions() as session, pytest.raises(Invalid, match="^Idempotency-Key: "):
        jobs.submit_job(
            session,
            JobIn(dataset="d", algorithm="pandr", preset="smoke"),
            jobs_claim,
            check=check_training,
        )
    assert counts(sessions) == (3, 1)
    with sessions() as session:
        assert session.scalar(select(func.count(Job.id))) == 0


def test_without_a_key_each_request_stores_its_batch(sessions) -> None:
    sent = batch(3)
    for _ in range(2):
        with sessions() as session:
            assert not ingest.store_batch(session, "d", sent).replayed
    assert counts(sessions) == (6, 0)


def test_a_write_that_fails_leaves_neither_rows_nor_key(sessions) -> None:
    sent = batch(4)
    claim = claim_for(sent, str(uuid.uuid4()))
    rows = None

    def write_then_fail() -> Answer:
        ingest._insert(session, rows)
        raise RuntimeError("the disk is full")

    with sessions() as session:
        rows = ingest.checked_rows(session, "d", sent)
        with pytest.raises(RuntimeError):
            write_once(session, claim, write_then_fail)
    assert counts(sessions) == (0, 0)
    with sessions() as session:  # the resend is a first request, and goes in
        assert not ingest.store_batch(session, "d", sent, claim).replayed
    assert counts(sessions) == (3, 1)


def test_a_job_resend_gets_the_job_as_first_answered(sessions) -> None:
    with sessions() as session:
        ingest.store_batch(session, "d", batch(5))
    request = JobIn(dataset="d", algorithm="pandr", preset="smoke")
    claim = Claim.of(
        str(uuid.uuid4()), idempotency.JOBS_ROUTE, None, request.model_dump_json().encode()
    )
    with sessions() as session:
        first = jobs.submit_job(session, request, claim, check=check_training)
    job = json.loads(first.content)
    assert first.status == 202 and job["state"] == "queued" and job["dataset"] == "d"
    with sessions() as session:
        session.get(Job, job["id"]).state = "running"
        session.commit()
    with sessions() as session:
        again = jobs.submit_job(session, request, claim, check=check_training)
    assert again.replayed and again.content == first.content  # queued, as answered then
    with sessions() as session:
        assert session.scalar(select(func.count(Job.id))) == 1


def test_racing_resends_store_one_batch(database_url: str, sessions) -> None:
    """RACERS threads, each with its own engine (as separate servers would be), send one
    batch with one key at once: every one gets the same answer, one batch is stored."""
    sent = batch(6)
    claim = claim_for(sent, str(uuid.uuid4()))
    starting = Barrier(RACERS)

    def send(_: int) -> Answer:
        engine = make_engine(database_url)
        try:
            with make_sessionmaker(engine)() as session:
                starting.wait()
                return ingest.store_batch(session, "d", sent, claim)
        finally:
            engine.dispose()

    with ThreadPoolExecutor(RACERS) as pool:
        answers = list(pool.map(send, range(RACERS)))
    assert len({answer.content for answer in answers}) == 1
    assert sum(not answer.replayed for answer in answers) == 1
    assert counts(sessions) == (3, 1)
    with sessions() as session:
        stored = session.scalars(select(Episode.id).order_by(Episode.id)).all()
    assert stored == json.loads(answers[0].content)["ids"]


def loser_waits(backend, sessions: sessionmaker[Session], loser: threading.Thread) -> bool:
    """Whether `loser` is held up by the winner's uncommitted write. On Postgres, seen:
    a session of the database waits on a lock (the key's unique index) while the loser
    runs; on SQLite, where the wait (for the write lock) shows nowhere, the loser still
    runs half a second on (it would have stored its batch in a few milliseconds)."""
    if backend.cluster is None:
        loser.join(0.5)
        return loser.is_alive()
    deadline = time.monotonic() + 30
    while loser.is_alive() and time.monotonic() < deadline:
        with sessions() as session:
            if session.scalar(LOCK_WAITS):
                return loser.is_alive()
        time.sleep(0.01)
    return False


def test_the_loser_of_a_race_past_the_key_check_returns_the_winners_answer(
    backend,
    sessions,
    monkeypatch,
) -> None:
    """The winner holds its batch and key uncommitted while the loser runs: on SQLite the
    loser waits for the write lock and then finds the key; on Postgres it passes the
    check, inserts its batch, waits on the key's unique index, fails when the winner
    commits, drops its batch and answers with the winner's answer."""
    sent = batch(7)
    claim = claim_for(sent, str(uuid.uuid4()))
    after_conflict = []
    winners_answer = idempotency._winners_answer
    monkeypatch.setattr(
        idempotency,
        "_winners_answer",
        lambda *args: after_conflict.append(1) or winners_answer(*args),
    )
    winner = sessions()
    rows = ingest.checked_rows(winner, "d", sent)
    begin_write(winner)
    ids = ingest._insert(winner, rows)
    first = Answer(201, json.dumps({"ids": ids}).encode())
    idempotency.record(winner, claim, first)
    answers: list[Answer] = []

    def lose() -> None:
        with sessions() as session:
            answers.append(ingest.store_batch(session, "d", sent, claim))

    loser = threading.Thread(target=lose)
    loser.start()
    assert loser_waits(backend, sessions, loser), "the loser did not wait for the winner"
    winner.commit()
    winner.close()
    loser.join(30)
    assert answers == [Answer(201, first.content, replayed=True)]
    assert counts(sessions) == (3, 1)
    assert after_conflict == ([1] if backend.cluster is not None else [])
