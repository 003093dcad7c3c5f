"""Training jobs: queue, runner and the worker process that trains outside the request path.

The server process never trains. `JobRunner` (a thread inside the server) starts one
worker process per job (`python -m server.worker JOB_ID`), at most `max_jobs` at a time.
The worker reads the dataset once, trains from memory, reports progress into the job
row, writes the checkpoint atomically and only then inserts the model row, in the same
transaction that marks the job succeeded: a model is visible whole or not at all.
"""

from __future__ import annotations

import logging
import os
import subprocess
import sys
import threading
from dataclasses import dataclass, field
from typing import Any

from sqlalchemy import select, update
from sqlalchemy.orm import Session, sessionmaker

from server.db import begin_write
from server.settings import Settings
from server.store.models import utc_now
from server.store.training import UNFINISHED_STATES, Job

log = logging.getLogger("pandr.jobs")
POLL_S = 0.5


def mark_unfinished_interrupted(sessions: sessionmaker[Session]) -> int:
    """At start-up no worker of ours is alive: a job still queued or running was interrupted."""
    with sessions() as session:
        begin_write(session)
        result = session.execute(
            update(Job)
            .where(Job.state.in_(UNFINISHED_STATES))
            .values(state="interrupted", finished=utc_now(), worker_pid=None,
                    error="the server stopped before the job finished")
        )
        session.commit()
        return result.rowcount or 0


@dataclass
class _Running:
    job_id: int
    process: subprocess.Popen[bytes]
    stderr_path: str


@dataclass
class JobRunner:
    """Starts queued jobs as worker processes and reaps them; wakes on `notify()`."""

    settings: Settings
    sessions: sessionmaker[Session]
    max_jobs: int = 1
    _running: dict[int, _Running] = field(default_factory=dict)
    _wake: threading.Event = field(default_factory=threading.Event)
    _stop: threading.Event = field(default_factory=threading.Event)
    _thread: threading.Thread | None = None

    def start(self) -> None:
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
        for running in list(self._running.values()):
            running.process.terminate()
        for running in list(self._running.values()):
            try:
                running.process.wait(timeout=10)
            except subprocess.TimeoutExpired:
                running.process.kill()
            self._reap(running, state="interrupted")

    def _loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._reap_finished()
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
            self._running[job_id] = self._spawn(job_id)

    def _claim_next(self) -> int | None:
        with self.sessions() as session:
            begin_write(session)
            job = session.scalar(
                select(Job).where(Job.state == "queued").order_by(Job.id).limit(1)
            )
            if job is None:
                session.rollback()
                return None
            job.state = "running"
            job.started = utc_now()
            session.commit()
            return job.id

    def _spawn(self, job_id: int) -> _Running:
        self.settings.ensure_dirs()
        logs = self.settings.data_dir / "logs"
        logs.mkdir(parents=True, exist_ok=True)
        stderr_path = str(logs / f"job-{job_id}.log")
        env = {**os.environ, **worker_environment(self.settings)}
        with open(stderr_path, "wb") as stderr:
            process = subprocess.Popen(
                [sys.executable, "-m", "server.worker", str(job_id), str(os.getpid())],
                stdout=subprocess.DEVNULL, stderr=stderr, env=env,
            )
        with self.sessions() as session:
            begin_write(session)
            session.execute(update(Job).where(Job.id == job_id).values(worker_pid=process.pid))
            session.commit()
        log.info("job %s started in worker pid %s", job_id, process.pid)
        return _Running(job_id, process, stderr_path)

    def _reap_finished(self) -> None:
        for job_id, running in list(self._running.items()):
            if running.process.poll() is not None:
                self._reap(running)
                del self._running[job_id]

    def _reap(self, running: _Running, state: str = "failed") -> None:
        """A worker that exited without settling its job fails it (a crash, an OOM kill), or
        leaves it `interrupted` when the server itself is stopping."""
        with self.sessions() as session:
            begin_write(session)
            job = session.get(Job, running.job_id)
            if job is not None and job.state in UNFINISHED_STATES:
                job.state = state
                job.finished = utc_now()
                job.error = (f"worker exited with code {running.process.returncode}: "
                             f"{_tail(running.stderr_path)}")
            session.commit()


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


def job_json(job: Job) -> dict[str, Any]:
    return {
        "id": job.id,
        "state": job.state,
        "algorithm": job.algorithm,
        "seed": job.seed,
        "preset": job.preset,
        "config": job.config,
        "progress": job.progress,
        "losses": job.losses,
        "model": job.model_id,
        "error": job.error,
        "created": job.created,
        "started": job.started,
        "finished": job.finished,
    }
