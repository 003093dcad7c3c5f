"""The store on both backends, in process: migrations up, down and up again, the models
match them, servers migrating at the same time, and the job queue's claim exactly once
under racing claimers (SKIP LOCKED on Postgres, the write lock on SQLite)."""

from __future__ import annotations

import subprocess
import sys
from collections import Counter
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from threading import Barrier

import pytest
from alembic.autogenerate import compare_metadata
from alembic.runtime.migration import MigrationContext
from sqlalchemy import func, select
from sqlalchemy.orm import Session

from server.db import make_engine, make_sessionmaker, normalise_url
from server.schema import downgrade, head_revision, upgrade
from server.services.jobs import JobLocks, claim_next_job, interrupt_orphaned_jobs
from server.store.tables import Base, Dataset, Job, utc_now
from tests.server.store_helpers import tables

REPO_ROOT = Path(__file__).resolve().parents[2]
STORE_TABLES = {
    "datasets",
    "policies",
    "episodes",
    "jobs",
    "models",
    "adaptations",
    "idempotency_keys",
}
JOBS = 60
CLAIMERS = 6


def test_upgrade_downgrade_upgrade(database_url: str) -> None:
    assert upgrade(database_url).at_head
    assert STORE_TABLES <= tables(database_url)
    assert downgrade(database_url, "base").current is None
    assert tables(database_url) & STORE_TABLES == set()
    again = upgrade(database_url)
    assert again.current == head_revision() and again.at_head
    assert STORE_TABLES <= tables(database_url)


def test_models_match_the_migrations(database_url: str) -> None:
    upgrade(database_url)
    engine = make_engine(database_url)
    try:
        with engine.connect() as connection:
            differences = compare_metadata(MigrationContext.configure(connection), Base.metadata)
    finally:
        engine.dispose()
    assert differences == [], "the ORM models and migrations/ disagree: add a migration"


@pytest.mark.slow
def test_servers_migrating_at_once_all_find_the_head(database_url: str, tmp_path: Path) -> None:
    """`server migrate` x3 started together (Alembic's context is per process, as servers
    are): all exit 0 and report the head; the schema is whole."""
    env = {
        "PATH": "/usr/bin:/bin",
        "PANDR_DATA_DIR": str(tmp_path / "data"),
        "PANDR_DATABASE_URL": database_url,
        "PYTHONPATH": str(REPO_ROOT),
    }
    processes = [
        subprocess.Popen(
            [sys.executable, "-m", "server.cli", "migrate"],
            cwd=REPO_ROOT,
            env=env,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        for _ in range(3)
    ]
    outputs = [(process.wait(120), process.stdout.read()) for process in processes]
    for code, output in outputs:
        assert code == 0, output
        assert f"database schema at {head_revision()}" in output, output
    assert STORE_TABLES <= tables(database_url)


def test_postgres_urls_mean_psycopg_3() -> None:
    assert normalise_url("postgresql://u@h/db") == "postgresql+psycopg://u@h/db"
    assert normalise_url("postgres://u@h:5/db") == "postgresql+psycopg://u@h:5/db"
    assert normalise_url("postgresql+psycopg://u@h/db") == "postgresql+psycopg://u@h/db"
    assert normalise_url("sqlite:///x.db") == "sqlite:///x.db"


def queue_jobs(url: str, count: int) -> list[int]:
    engine = make_engine(url)
    try:
        with Session(engine) as session:
            dataset = Dataset(name="claims", domain="spaceship-charge")
            session.add(dataset)
            session.flush()
            jobs = [
                Job(
                    dataset_id=dataset.id,
                    algorithm="pandr",
                    seed=i,
                    preset="smoke",
                    config={},
                    state="queued",
                    progress={},
                    losses={},
                    created=utc_now(),
                )
                for i in range(count)
            ]
            session.add_all(jobs)
            session.commit()
            return [job.id for job in jobs]
    finally:
        engine.dispose()


def test_racing_claimers_claim_each_job_exactly_once(database_url: str) -> None:
    """CLAIMERS threads, each with its own engine (as separate servers would be), claim
    in rounds until the queue is empty; every job is claimed once and ends `running`.

    All claimers start each round together, so every round is a race for the head of the
    queue. Free-running claimers let one thread drain the queue before the others
    started (seen on SQLite), and then nothing raced.
    """
    upgrade(database_url)
    queued = queue_jobs(database_url, JOBS)
    rounds = JOBS // CLAIMERS + 1
    round_start = Barrier(CLAIMERS, timeout=60)

    def claim_all(_: int) -> list[int]:
        engine = make_engine(database_url)
        sessions = make_sessionmaker(engine)
        locks = JobLocks(engine) if engine.dialect.name == "postgresql" else None
        claimed: list[int] = []
        try:
            for _ in range(rounds):
                round_start.wait()
                if (job_id := claim_next_job(sessions, locks)) is not None:
                    claimed.append(job_id)
            return claimed
        finally:
            if locks is not None:
                locks.close()
            engine.dispose()

    with ThreadPoolExecutor(CLAIMERS) as pool:
        per_claimer = list(pool.map(claim_all, range(CLAIMERS)))
    claims = Counter(job_id for claimed in per_claimer for job_id in claimed)
    assert sorted(claims) == queued and set(claims.values()) == {1}
    assert all(per_claimer), "a claimer claimed nothing: no race happened"
    engine = make_engine(database_url)
    try:
        with Session(engine) as session:
            states = session.execute(select(Job.state, func.count()).group_by(Job.state)).all()
    finally:
        engine.dispose()
    assert dict(states) == {"running": JOBS}
    print(f"claims per claimer: {[len(c) for c in per_claimer]}")


def test_a_running_job_nobody_holds_is_interrupted(backend, database_url: str) -> None:
    """Postgres: a held job stays running; once its holder's connection is gone (the server
    died), the orphan check interrupts it, and leaves queued jobs alone."""
    if backend.cluster is None:
        pytest.skip(
            "Postgres only: on SQLite one server owns the store and interrupts "
            "every unfinished job at start-up"
        )
    upgrade(database_url)
    held, dropped, waiting = queue_jobs(database_url, 3)
    engine = make_engine(database_url)
    sessions = make_sessionmaker(engine)
    holder, other = JobLocks(engine), JobLocks(engine)
    try:
        assert claim_next_job(sessions, holder) == held
        assert claim_next_job(sessions, other) == dropped
        other.close()  # as if that server had died
        assert interrupt_orphaned_jobs(sessions) == 1
        with Session(engine) as session:
            states = {job.id: job.state for job in session.scalars(select(Job))}
        assert states == {held: "running", dropped: "interrupted", waiting: "queued"}
    finally:
        holder.close()
        engine.dispose()
