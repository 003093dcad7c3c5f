"""Training jobs as Ray tasks: the launcher of a server with PANDR_RAY_ADDRESS set.

Imported only then (server.services.jobs.make_launcher), so ray stays an optional extra. The
server is a Ray driver on the cluster at that address; each job is one task of 1 CPU
that runs `server.worker.run_job` in a fresh worker process (`max_calls=1`), with the
worker's environment (data dir, database URL, one thread) as the task's runtime env. The
task reports to the job row through the database, as a local worker does, so on more than
one node the store must be Postgres and the data dir shared (docs/operations.md).

A task whose worker dies (SIGKILL, OOM, its node lost) is run again by Ray, once
(`TASK_RETRIES`); when the retry dies too, the job ends `interrupted`. Cancellation past
its grace and server shutdown stop the task with `ray.cancel(force=True)`. Should the
server die, Ray ends the tasks it owned (their driver is gone), and a worker whose job
row left `running` stops at its next check.
"""

from __future__ import annotations

import logging
import signal
import threading
import traceback
from dataclasses import dataclass

import ray
from ray.exceptions import RayError, RayTaskError, TaskCancelledError

from server.services.jobs import Ended, worker_environment
from server.settings import Settings
from server.worker import run_job

log = logging.getLogger("pandr.jobs")
TASK_RETRIES = 1


def run_training_job(job_id: int) -> int:
    """The Ray task: the worker's own entry, with no parent process to watch."""
    return run_job(job_id)


@dataclass
class RayWorker:
    ref: ray.ObjectRef

    def ended(self) -> Ended | None:
        ready, _ = ray.wait([self.ref], timeout=0)
        return _outcome(self.ref) if ready else None

    def stop(self) -> None:
        ray.cancel(self.ref, force=True)

    def wait_ended(self, timeout_s: float) -> Ended:
        ray.wait([self.ref], timeout=timeout_s)
        return self.ended() or Ended("interrupted", "its Ray task did not end when cancelled")


def _outcome(ref: ray.ObjectRef) -> Ended:
    """What a finished task left a job it did not settle: a failure of the task itself
    fails the job, a lost worker (after its retry) or a cancelled task interrupts it."""
    try:
        code = ray.get(ref)
    except RayTaskError as error:
        return Ended("failed", f"the Ray task failed: {_last_line(error)}")
    except TaskCancelledError:
        return Ended("interrupted", "its Ray task was cancelled")
    except RayError as error:
        return Ended(
            "interrupted",
            f"the Ray worker running the job died ({TASK_RETRIES} retry spent): "
            f"{_last_line(error)}",
        )
    return Ended("failed", f"the Ray task returned {code} without settling the job")


def _last_line(error: BaseException) -> str:
    lines = traceback.format_exception_only(type(error), error)
    return "".join(lines).strip().splitlines()[-1][:1000]


class RayLauncher:
    def __init__(self, settings: Settings) -> None:
        self.address = settings.ray_address
        self._task = ray.remote(
            num_cpus=1,
            max_retries=TASK_RETRIES,
            max_calls=1,
            runtime_env={"env_vars": worker_environment(settings)},
        )(run_training_job)

    def start(self) -> None:
        """Connect as a driver. ray.init replaces the main thread's SIGTERM handler with
        one that exits at once; uvicorn's is put back, so a SIGTERM still shuts down
        cleanly (and cancels the tasks)."""
        main = threading.current_thread() is threading.main_thread()
        handler = signal.getsignal(signal.SIGTERM) if main else None
        ray.init(address=self.address, log_to_driver=False)
        if handler is not None:
            signal.signal(signal.SIGTERM, handler)
        log.info("training on the Ray cluster at %s: %s", self.address, ray.cluster_resources())

    def launch(self, job_id: int) -> RayWorker:
        ref = self._task.remote(job_id)
        log.info("job %s handed to Ray (object %s)", job_id, ref.hex())
        return RayWorker(ref)

    def close(self) -> None:
        ray.shutdown()
