"""The training worker: `run_job(JOB_ID, PARENT_PID)` in one process per job, forked from
the server's forkserver (server/services/jobs.py, LocalLauncher) or run by hand as
`python -m server.worker JOB_ID PARENT_PID`, or `run_job(JOB_ID)` inside a Ray task
(server/services/ray_launcher.py).

It is the only bridge between the store and learning: it records its pid in the job row,
reads the dataset once into arrays, trains from memory, reports progress into the job row
(throttled), and on success writes the checkpoint atomically before inserting the model
row. It stops by itself when the job is cancelled, when the row says the job is no longer
running (settled by a restarted server or an orphan check), or, as a local process, when
its parent has changed: the forkserver exits when its server does.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
import uuid
from dataclasses import dataclass
from typing import Any

import torch

from server.db import begin_write, make_engine, make_sessionmaker
from server.learning.checkpoint import model_to_safetensors
from server.learning.data import OfflineData
from server.learning.presets import make_config
from server.learning.trainer import Cancelled, train
from server.settings import Settings
from server.store.arrays import load_dataset_arrays
from server.store.files import write_model_files
from server.store.tables import Dataset, Job, Model, utc_now
from shared.training_schemas import HISTORY_POINTS

PROGRESS_EVERY_S = 0.5
CANCEL_CHECK_EVERY_S = 0.5


class LossHistory:
    """The training curves of one job: per stage, at most `limit` {step, losses} points in
    step order, evenly spaced over the reports received.

    Every report is kept until the stage holds `limit - 1`; then every other point goes and
    only every other report is kept from there on (the stride doubles), so the points stay
    evenly spaced however long the stage runs. The stage's latest report is always last.
    """

    def __init__(self, limit: int = HISTORY_POINTS) -> None:
        if limit < 2:
            raise ValueError("limit must be >= 2")
        self.limit = limit
        self._points: dict[str, list[dict[str, Any]]] = {}
        self._stride: dict[str, int] = {}
        self._seen: dict[str, int] = {}
        self._latest: dict[str, dict[str, Any]] = {}

    def add(self, stage: str, step: int, losses: dict[str, Any]) -> None:
        point = {"step": int(step), "losses": {k: float(v) for k, v in losses.items()}}
        seen = self._seen.get(stage, 0)
        self._seen[stage] = seen + 1
        self._latest[stage] = point
        stride = self._stride.setdefault(stage, 1)
        if seen % stride:
            return
        points = self._points.setdefault(stage, [])
        points.append(point)
        if len(points) > self.limit - 1:  # one place stays for the latest report
            del points[1::2]
            self._stride[stage] = stride * 2

    def to_json(self) -> dict[str, list[dict[str, Any]]]:
        curves = {}
        for stage, points in self._points.items():
            latest = self._latest[stage]
            curves[stage] = points + ([latest] if points[-1] is not latest else [])
        return curves


class JobContext:
    """Progress reporting and cancellation checks for one job, throttled to the database.

    `parent_pid`: the process this one was started by, which lives as long as the server
    (its forkserver; None in a Ray task, whose owner's death Ray handles). After
    `should_stop()` said yes, `stop_state` is the state to settle the job with, or None
    where the row was settled by someone else already."""

    def __init__(self, sessions, job_id: int, parent_pid: int | None) -> None:
        self.sessions = sessions
        self.job_id = job_id
        self.parent_pid = parent_pid
        self.stop_state: str | None = None
        self._last_report = 0.0
        self._last_check = 0.0
        self._losses: dict[str, Any] = {}
        self._progress: dict[str, Any] = {}
        self.history = LossHistory()

    def progress(self, report: dict[str, Any]) -> None:
        now = time.monotonic()
        stage = report.get("stage", "train")
        self._losses[stage] = report.get("losses", {})
        self.history.add(stage, report.get("step", 0), self._losses[stage])
        self._progress = {k: v for k, v in report.items() if k != "losses"}
        if now - self._last_report < PROGRESS_EVERY_S and report.get("fraction", 0) < 1.0:
            return
        self._last_report = now
        self._update(progress=self.current_progress(), losses=dict(self._losses))

    def current_progress(self) -> dict[str, Any]:
        """The latest report and, under "history", the loss curves (split out as the job's
        `history` field by server.store.jobs.job_out)."""
        return {**self._progress, "history": self.history.to_json()}

    def should_stop(self) -> bool:
        if self.parent_pid is not None and os.getppid() != self.parent_pid:
            self.stop_state = "interrupted"  # the server died: nobody will collect this result
            return True
        now = time.monotonic()
        if now - self._last_check < CANCEL_CHECK_EVERY_S:
            return False
        self._last_check = now
        with self.sessions() as session:
            job = session.get(Job, self.job_id)
            if job.state != "running":
                return True  # settled elsewhere; stop_state stays None
            if job.cancel_requested:
                self.stop_state = "cancelled"
            return bool(job.cancel_requested)

    def _update(self, **values: Any) -> None:
        with self.sessions() as session:
            begin_write(session)
            job = session.get(Job, self.job_id)
            for key, value in values.items():
                setattr(job, key, value)
            session.commit()


@dataclass
class Work:
    """What one job trains: read once, before training."""

    arrays: Any
    algorithm: str
    config: Any
    seed: int
    domain: str
    dataset_id: int


def begin_job(sessions, job_id: int) -> Work | None:
    """Record this process as the job's worker and read its work; None if the job is not
    to run after all: settled meanwhile, or cancelled before its worker started (a Ray
    task that waited for a CPU, or a retried one), which settles it here."""
    with sessions() as session:
        begin_write(session)
        job = session.get_one(Job, job_id)
        if job.state != "running" or job.cancel_requested:
            if job.state == "running":
                job.state, job.finished = "cancelled", utc_now()
            session.commit()
            return None
        job.worker_pid = os.getpid()
        session.commit()
        dataset = session.get_one(Dataset, job.dataset_id)
        return Work(
            load_dataset_arrays(session, dataset.name),
            job.algorithm,
            make_config(job.preset, job.config),
            job.seed,
            dataset.domain,
            dataset.id,
        )


def run_job(job_id: int, parent_pid: int | None = None) -> int:
    """Train job `job_id` and settle it (settings from PANDR_* variables). `parent_pid`:
    the server process that started this worker; None in a Ray task."""
    settings = Settings()
    torch.set_num_threads(1)
    engine = make_engine(settings.resolved_database_url)
    sessions = make_sessionmaker(engine)
    work = begin_job(sessions, job_id)
    if work is None:
        return 0
    context = JobContext(sessions, job_id, parent_pid)
    try:
        model = train(
            OfflineData.from_arrays(work.arrays),
            work.algorithm,
            work.config,
            work.seed,
            progress=context.progress,
            should_stop=context.should_stop,
        )
    except Cancelled:
        if context.stop_state is not None:
            context._update(
                state=context.stop_state, finished=utc_now(), progress=context.current_progress()
            )
        return 0
    except Exception as error:
        context._update(
            state="failed",
            finished=utc_now(),
            progress=context.current_progress(),
            error=f"{type(error).__name__}: {error}\n{traceback.format_exc()[-1500:]}",
        )
        return 1
    save_model(
        settings,
        sessions,
        job_id,
        work.dataset_id,
        work.domain,
        model,
        context._losses,
        context.current_progress(),
    )
    return 0


def save_model(
    settings: Settings,
    sessions,
    job_id: int,
    dataset_id: int,
    domain: str,
    model,
    losses: dict[str, Any],
    progress: dict[str, Any] | None = None,
) -> None:
    weights, model_config = model_to_safetensors(model)
    stem = f"model-{job_id}-{uuid.uuid4().hex[:12]}"
    sidecar: dict[str, Any] = {
        "domain": domain,
        "algorithm": model.algorithm,
        "config": model_config,
        "metrics": model_config["metrics"],
    }
    weights_file, digest = write_model_files(settings.checkpoints_dir, stem, weights, sidecar)
    with sessions() as session:
        begin_write(session)
        job = session.get_one(Job, job_id)
        if job.state != "running":
            # settled meanwhile (on Postgres, interrupted as an orphan): the checkpoint stays
            # unreferenced, as after a crash between its rename and this commit
            print(f"job {job_id} is {job.state}: its model is not recorded", file=sys.stderr)
            return
        row = Model(
            job_id=job_id,
            dataset_id=dataset_id,
            seed=job.seed,
            weights_file=weights_file,
            weights_sha256=digest,
            created=utc_now(),
            **sidecar,
        )
        session.add(row)
        session.flush()
        job.model_id = row.id
        job.state = "succeeded"
        job.finished = utc_now()
        job.losses = losses
        job.progress = {**(job.progress or {}), **(progress or {}), "fraction": 1.0}
        session.commit()


def main(argv: list[str]) -> int:
    if len(argv) != 3:
        print("usage: python -m server.worker JOB_ID PARENT_PID", file=sys.stderr)
        return 2
    return run_job(int(argv[1]), int(argv[2]))


if __name__ == "__main__":
    sys.exit(main(sys.argv))
