"""The training worker: `python -m server.worker JOB_ID PARENT_PID`, one process per job.

It is the only bridge between the store and learning: it reads the dataset once into
arrays, trains from memory, reports progress into the job row (throttled), and on
success writes the checkpoint atomically before inserting the model row. It stops by
itself when the job is cancelled or when the server that started it has died.
"""

from __future__ import annotations

import os
import sys
import time
import traceback
import uuid
from typing import Any

import torch

from server.checkpoints import write_model_files
from server.db import begin_write, make_engine, make_sessionmaker
from server.learning.checkpoint import model_to_safetensors
from server.learning.data import OfflineData
from server.learning.presets import make_config
from server.learning.trainer import Cancelled, train
from server.settings import Settings
from server.store.arrays import load_dataset_arrays
from server.store.models import Dataset, utc_now
from server.store.training import Job, Model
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
    """Progress reporting and cancellation checks for one job, throttled to the database."""

    def __init__(self, sessions, job_id: int, parent_pid: int) -> None:
        self.sessions = sessions
        self.job_id = job_id
        self.parent_pid = parent_pid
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
        `history` field by server.store.training_queries.job_out)."""
        return {**self._progress, "history": self.history.to_json()}

    def should_stop(self) -> bool:
        if os.getppid() != self.parent_pid:
            return True  # the server died: nobody will ever collect this result
        now = time.monotonic()
        if now - self._last_check < CANCEL_CHECK_EVERY_S:
            return False
        self._last_check = now
        with self.sessions() as session:
            return bool(session.get(Job, self.job_id).cancel_requested)

    def _update(self, **values: Any) -> None:
        with self.sessions() as session:
            begin_write(session)
            job = session.get(Job, self.job_id)
            for key, value in values.items():
                setattr(job, key, value)
            session.commit()


def run_job(job_id: int, parent_pid: int) -> int:
    settings = Settings()
    torch.set_num_threads(1)
    engine = make_engine(settings.resolved_database_url)
    sessions = make_sessionmaker(engine)
    context = JobContext(sessions, job_id, parent_pid)
    with sessions() as session:
        job = session.get_one(Job, job_id)
        dataset = session.get_one(Dataset, job.dataset_id)
        config = make_config(job.preset, job.config)
        arrays = load_dataset_arrays(session, dataset.name)
        algorithm, seed, domain, dataset_id = job.algorithm, job.seed, dataset.domain, dataset.id
    try:
        model = train(
            OfflineData.from_arrays(arrays),
            algorithm,
            config,
            seed,
            progress=context.progress,
            should_stop=context.should_stop,
        )
    except Cancelled:
        state = "cancelled" if os.getppid() == parent_pid else "interrupted"
        context._update(state=state, finished=utc_now(), progress=context.current_progress())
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
        dataset_id,
        domain,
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
    sidecar = {
        "domain": domain,
        "algorithm": model.algorithm,
        "config": model_config,
        "metrics": model_config["metrics"],
    }
    weights_file, digest = write_model_files(settings.checkpoints_dir, stem, weights, sidecar)
    with sessions() as session:
        begin_write(session)
        job = session.get(Job, job_id)
        if job.state != "running":
            # settled meanwhile (on Postgres, interrupted as an orphan): the checkpoint stays
            # unreferenced, as after a crash between its rename and this commit
            print(f"job {job_id} is {job.state}: its model is not recorded", file=sys.stderr)
            return
        row = Model(
            job_id=job_id,
            dataset_id=dataset_id,
            domain=domain,
            algorithm=model.algorithm,
            seed=job.seed,
            config=model_config,
            metrics=model_config["metrics"],
            weights_file=weights_file,
            weights_sha256=digest,
            created=utc_now(),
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
