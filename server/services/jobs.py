"""Training jobs: queue, runner and the worker process that trains outside the request path.

The server process never trains. `JobRunner` (a thread inside the server) starts one
worker per job through its launcher, at most `max_jobs` at a time: a local process
(forked from the server's forkserver, the default: LocalLauncher), or with `ray_address` set a
Ray task that runs the same entry on the cluster (server/services/ray_launcher.py). The worker
reads the dataset once, trains from memory, reports progress into the job row, writes the
checkpoint atomically and only then inserts the model row, in the same transaction that
marks the job succeeded: a model is visible whole or not at all.

On Postgres several servers may share one database (docs/operations.md, "The store").
A runner claims a job with `SELECT ... FOR UPDATE SKIP LOCKED`, so each queued job goes
to exactly one runner, and holds a session-level advisory lock on the job's id for as
long as it runs it, on a connection of its own. A job left `running` whose lock nobody
holds belongs to a runner that died: any runner interrupts it (at start-up and every
`ORPHAN_CHECK_S`). Queued jobs outlive a server restart there, for the other replicas.
On SQLite one server owns the store: BEGIN IMMEDIATE serialises claims, and at start-up
every unfinished job, queued or running, was interrupted.
"""

from __future__ import annotations

import logging
import multiprocessing
import os
import sys
import threading
import time
from dataclasses import dataclass, field
from multiprocessing.process import BaseProcess
from typing import Any, Protocol, cast

from sqlalchemy import Connection, CursorResult, Engine, func, select, update
from sqlalchemy.orm import Session, sessionmaker

from server.db import begin_write, is_postgres
from server.settings import Settings
from server.store.tables import UNFINISHED_STATES, Job, utc_now
from shared.processes import become_forked_worker

log = logging.getLogger("pandr.jobs")
POLL_S = 0.5
ORPHAN_CHECK_S = 5.0
JOB_LOCK_SPACE = 0x70616E64  # "pand": the first key of pandr's advisory locks, the job id second
STOP_WAIT_S = 10.0
ORPHAN_ERROR = "the server running the job stopped before the job finished"
SHUTDOWN_ERROR = "the server stopped before the job finished"


def cancel_error(grace_s: float) -> str:
    return f"stopped {grace_s:g} s after the cancel request, which it had not obeyed"


def _engine(sessions: sessionmaker[Session]) -> Engine:
    return sessions.kw["bind"]


def mark_unfinished_interrupted(sessions: sessionmaker[Session]) -> int:
    """At start-up no worker of ours is alive. SQLite (one server per store): a job still
    queued or running was interrupted. Postgres (shared by replicas): only the running jobs
    that no live runner holds were (`interrupt_orphaned_jobs`); queued ones wait for a runner."""
    if is_postgres(_engine(sessions)):
        return interrupt_orphaned_jobs(sessions)
    with sessions() as session:
        begin_write(session)
        result = session.execute(
            update(Job)
            .where(Job.state.in_(UNFINISHED_STATES))
            .values(
                state="interrupted",
                finished=utc_now(),
                worker_pid=None,
                error=SHUTDOWN_ERROR,
            )
        )
        session.commit()
        return cast(CursorResult[Any], result).rowcount or 0  # what DML executes to


def interrupt_orphaned_jobs(sessions: sessionmaker[Session]) -> int:
    """Postgres: mark `interrupted` every running job whose advisory lock is free (its runner
    died with its database connection). Rows being written just now are skipped (SKIP LOCKED)
    and looked at next time; the transaction-level locks taken here end with it."""
    with sessions() as session:
        running = session.scalars(
            select(Job.id).where(Job.state == "running").with_for_update(skip_locked=True)
        ).all()
        orphans = [
            job_id
            for job_id in running
            if session.scalar(select(func.pg_try_advisory_xact_lock(JOB_LOCK_SPACE, job_id)))
        ]
        if orphans:
            session.execute(
                update(Job)
                .where(Job.id.in_(orphans))
                .values(
                    state="interrupted", finished=utc_now(), worker_pid=None, error=ORPHAN_ERROR
                )
            )
            log.warning("interrupted orphaned jobs %s", orphans)
        session.commit()
        return len(orphans)


class JobLocks:
    """Postgres: the advisory locks a runner holds on the jobs it runs, on one autocommit
    connection that lives as long as the runner; if the process dies, so do its locks."""

    def __init__(self, engine: Engine) -> None:
        self._engine = engine
        self._connection: Connection | None = None

    def _conn(self) -> Connection:
        if self._connection is None or self._connection.invalidated:
            connection = self._engine.connect().execution_options(isolation_level="AUTOCOMMIT")
            connection.detach()  # closed for real on close(): a pooled one would keep the locks
            self._connection = connection
        return self._connection

    def hold(self, job_id: int) -> None:
        self._conn().execute(select(func.pg_advisory_lock(JOB_LOCK_SPACE, job_id)))

    def release(self, job_id: int) -> None:
        self._conn().execute(select(func.pg_advisory_unlock(JOB_LOCK_SPACE, job_id)))

    def close(self) -> None:
        if self._connection is not None:
            self._connection.close()
            self._connection = None


def claim_next_job(sessions: sessionmaker[Session], locks: JobLocks | None = None) -> int | None:
    """Move the oldest queued job to `running` and return its id; None if none is queued.

    Exactly once across processes: on SQLite the BEGIN IMMEDIATE transaction holds the
    database's write lock; on Postgres the row stays locked (FOR UPDATE) until the commit
    and other claimers skip it (SKIP LOCKED). `locks` takes the job's advisory lock before
    the commit, so no orphan check can ever see the job running and unheld.
    """
    with sessions() as session:
        begin_write(session)
        job = session.scalar(
            select(Job)
            .where(Job.state == "queued")
            .order_by(Job.id)
            .limit(1)
            .with_for_update(skip_locked=True)
        )
        if job is None:
            session.rollback()
            return None
        job_id = job.id
        if locks is not None:
            locks.hold(job_id)
        try:
            job.state = "running"
            job.started = utc_now()
            session.commit()
        except BaseException:
            if locks is not None:
                locks.release(job_id)
            raise
        return job_id


@dataclass(frozen=True)
class Ended:
    """How a worker ended, for a job it left unsettled: the state to give the job, and why."""

    state: str
    error: str


class Worker(Protocol):
    """One job's training, as a launcher started it."""

    def ended(self) -> Ended | None:
        """None while it runs; once it has ended, what a job it left unsettled becomes."""

    def stop(self) -> None:
        """Ask it to stop now, without waiting (cancellation past its grace, shutdown)."""

    def wait_ended(self, timeout_s: float) -> Ended:
        """After `stop()`: wait for the end (forcing it past `timeout_s`) and say how it went."""


class Launcher(Protocol):
    """Starts one job's worker: a local process (default), or a Ray task."""

    def start(self) -> None:
        """Connect to what runs the workers (before the first launch)."""

    def launch(self, job_id: int) -> Worker: ...

    def close(self) -> None:
        """After the last worker is reaped."""


class RayNotInstalled(RuntimeError):
    """PANDR_RAY_ADDRESS is set, but ray is not importable."""


# What a job's worker imports before it trains: the learner (torch) and torch._dynamo, which
# torch.optim imports at an optimiser's first step even where nothing is compiled. The
# forkserver pays for it once per server and forks every job's worker from there
# (benchmarks/job_start.py measures the first job against the later ones).
WORKER_PRELOAD = ["server.services.jobs", "server.worker", "torch._dynamo"]


@dataclass
class LocalWorker:
    process: BaseProcess
    stderr_path: str
    _code: int | None = None

    def ended(self) -> Ended | None:
        if self._code is None and self.process.exitcode is not None:
            self._settle()
        return None if self._code is None else self._exited(self._code)

    def stop(self) -> None:
        if self._code is None:
            self.process.terminate()

    def wait_ended(self, timeout_s: float) -> Ended:
        if self._code is None:
            self.process.join(timeout_s)
            if self.process.exitcode is None:
                self.process.kill()
                self.process.join()
            self._settle()
        return self._exited(cast(int, self._code))

    def _settle(self) -> None:
        self._code = self.process.exitcode
        self.process.close()  # its sentinel's file descriptor

    def _exited(self, code: int) -> Ended:
        return Ended("failed", f"worker exited with code {code}: {_tail(self.stderr_path)}")


@dataclass
class LocalLauncher:
    """One process per job, forked from this server's forkserver (WORKER_PRELOAD), running
    `server.worker.run_job`, named `pandr-job-N`; its stdout and stderr go to
    `<data dir>/logs/job-N.log`."""

    settings: Settings

    def start(self) -> None:
        pass

    def launch(self, job_id: int) -> LocalWorker:
        self.settings.ensure_dirs()
        logs = self.settings.data_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        stderr_path = str(logs / f"job-{job_id}.log")
        context = multiprocessing.get_context("forkserver")
        context.set_forkserver_preload(WORKER_PRELOAD)
        process = context.Process(
            target=run_forked_worker,
            args=(job_id, stderr_path, worker_environment(self.settings)),
            name=f"pandr-job-{job_id}",
        )
        process.start()
        log.info("job %s started in worker pid %s", job_id, process.pid)
        return LocalWorker(process, stderr_path)

    def close(self) -> None:
        pass


def run_forked_worker(job_id: int, stderr_path: str, environment: dict[str, str]) -> None:
    """A job's worker, in a process forked from the forkserver: the job's environment and
    log, then `run_job`. Its parent is the forkserver, which exits when the server does;
    the worker stops when its parent changes (JobContext.should_stop)."""
    parent = os.getppid()
    become_forked_worker(f"pandr-job-{job_id}")
    os.environ.update(environment)
    with open(stderr_path, "wb") as log_file, open(os.devnull, "wb") as devnull:
        os.dup2(log_file.fileno(), 2)
        os.dup2(devnull.fileno(), 1)
    from server.worker import run_job

    sys.exit(run_job(job_id, parent))


def make_launcher(settings: Settings) -> Launcher:
    """Local worker processes, or Ray tasks when `ray_address` is set (ray imported only then)."""
    if not settings.ray_address:
        return LocalLauncher(settings)
    try:
        from server.services.ray_launcher import RayLauncher
    except ModuleNotFoundError as error:
        if (error.name or "").partition(".")[0] != "ray":
            raise
        raise RayNotInstalled(
            "PANDR_RAY_ADDRESS (--ray-address) needs the [ray] extra (ray is not "
            "installed): pip install 'pandr[ray]'"
        ) from None
    return RayLauncher(settings)


@dataclass
class _Running:
    job_id: int
    worker: Worker
    cancel_seen: float | None = None  # when the runner first saw the job's cancel request
    stopped: Ended | None = None  # why the runner stopped it: the job's state, and the reason


@dataclass
class JobRunner:
    """Starts queued jobs through its launcher and reaps them; wakes on `notify()`.

    A running job whose cancel request its worker has not obeyed within `cancel_grace_s`
    (a Ray task still waiting for a CPU, a worker still loading its dataset) is stopped
    and ends `cancelled`."""

    settings: Settings
    sessions: sessionmaker[Session]
    launcher: Launcher
    max_jobs: int = 1
    _running: dict[int, _Running] = field(default_factory=dict)
    _wake: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None
    _locks: JobLocks | None = None
    _next_orphan_check: float = 0.0

    def start(self) -> None:
        engine = _engine(self.sessions)
        if is_postgres(engine):
            self._locks = JobLocks(engine)
        self.launcher.start()
        self._thread = threading.Thread(target=self._loop, name="pandr-job-runner", daemon=True)
        self._thread.start()

    def notify(self) -> None:
        self._wake.set()

    def stop(self) -> None:
        """Stop the runner; the jobs it was running end `interrupted` (the server stopped)."""
        self._stop.set()
        self._wake.set()
        if self._thread is not None:
            self._thread.join(timeout=5)
        for running in self._running.values():
            running.stopped = Ended("interrupted", SHUTDOWN_ERROR)
            running.worker.stop()
        for running in list(self._running.values()):
            self._reap(running, running.worker.wait_ended(STOP_WAIT_S))
        self._running.clear()
        self.launcher.close()
        if self._locks is not None:
            self._locks.close()

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._reap_finished()
                self._enforce_cancels()
                self._check_orphans()
                self._start_queued()
            except Exception:  # the runner must outlive any one bad job
                log.exception("job runner iteration failed")
            self._wake.wait(POLL_S)
            self._wake.clear()

    def _start_queued(self) -> None:
        while len(self._running) < self.max_jobs:
            job_id = self._claim_next()
            if job_id is None:
                return
            try:
                self._running[job_id] = _Running(job_id, self.launcher.launch(job_id))
            except Exception as error:
                self._settle_unspawned(job_id, error)
                raise

    def _settle_unspawned(self, job_id: int, error: Exception) -> None:
        """A claimed job whose worker could not start fails (else it would stay running)."""
        with self.sessions() as session:
            begin_write(session)
            session.execute(
                update(Job)
                .where(Job.id == job_id)
                .values(
                    state="failed",
                    finished=utc_now(),
                    error=f"the worker could not start: {type(error).__name__}: {error}",
                )
            )
            session.commit()
        if self._locks is not None:
            self._locks.release(job_id)

    def _claim_next(self) -> int | None:
        return claim_next_job(self.sessions, self._locks)

    def _check_orphans(self) -> None:
        if self._locks is None or time.monotonic() < self._next_orphan_check:
            return
        self._next_orphan_check = time.monotonic() + ORPHAN_CHECK_S
        interrupt_orphaned_jobs(self.sessions)

    def _enforce_cancels(self) -> None:
        """Stop the workers of jobs cancelled more than `cancel_grace_s` ago and still running."""
        if not self._running:
            return
        with self.sessions() as session:
            asked = session.scalars(
                select(Job.id).where(
                    Job.id.in_(list(self._running)), Job.state == "running", Job.cancel_requested
                )
            ).all()
        now = time.monotonic()
        for job_id in asked:
            running = self._running[job_id]
            running.cancel_seen = running.cancel_seen or now
            grace_s = self.settings.cancel_grace_s
            if running.stopped is None and now - running.cancel_seen >= grace_s:
                log.warning("job %s ignored its cancel request: stopping it", job_id)
                running.stopped = Ended("cancelled", cancel_error(grace_s))
                running.worker.stop()

    def _reap_finished(self) -> None:
        for job_id, running in list(self._running.items()):
            ended = running.worker.ended()
            if ended is not None:
                self._reap(running, ended)
                del self._running[job_id]

    def _reap(self, running: _Running, ended: Ended) -> None:
        """A worker that ended without settling its job: the job takes the state the runner
        stopped it for, or what the launcher says of the end (a crashed local worker
        fails it; a Ray worker lost for good interrupts it)."""
        if running.stopped is not None:
            ended = Ended(running.stopped.state, f"{running.stopped.error} ({ended.error})")
        with self.sessions() as session:
            begin_write(session)
            job = session.get(Job, running.job_id)
            if job is not None and job.state in UNFINISHED_STATES:
                job.state = ended.state
                job.finished = utc_now()
                job.error = ended.error
            session.commit()
        if self._locks is not None:
            self._locks.release(running.job_id)


def worker_environment(settings: Settings) -> dict[str, str]:
    return {
        "PANDR_DATA_DIR": str(settings.data_dir.resolve()),
        "PANDR_DATABASE_URL": settings.resolved_database_url,
        "OMP_NUM_THREADS": "1",
    }


def _tail(path: str, limit: int = 2000) -> str:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(0, f.tell() - limit))
            return f.read().decode(errors="replace").strip()
    except OSError:
        return ""
