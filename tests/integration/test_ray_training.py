"""Training jobs as Ray tasks: real `server serve` processes with PANDR_RAY_ADDRESS on a
Ray head that the module starts (benchmarks/ray_cluster.py: 1 CPU, its own ports, token
and temp dir), training on a small synthetic dataset (no collection: how the jobs learn
does not matter here).

- a job trains in a Ray worker (a process of the head's session, not of the server) and
  succeeds, its progress, losses and history in the job row while it runs and after;
- a Ray worker killed mid-job is retried once; killed again, the job ends `interrupted`;
- a cancel stops a training task (the worker obeys) and one that still waits for Ray's
  only CPU (the runner's `ray.cancel`), both end `cancelled`;
- a server stopped, or killed, during a job: the task ends with it, the job `interrupted`.
"""

from __future__ import annotations

import os
import signal
import sqlite3
from collections.abc import Iterator

import pytest

from benchmarks.ray_cluster import RayHead, session_members
from tests.conftest import LiveServer, ServerFactory
from tests.integration.conftest import job_files, post_tiny_dataset, wait_for_job
from tests.integration.processes import command_line, descendants, is_gone, wait_until

pytest.importorskip("ray")

LONG_CONFIG = {"representation_steps": 200_000}
# How long the runner gives a cancelled job to stop (PANDR_CANCEL_GRACE_S, 10 s by default)
# before it stops the task itself: the waiting task of the cancel test waits that long.
CANCEL_GRACE_S = 2.0
READY_S = 180.0  # the server connects to Ray before it answers /ready
RAY_TASK = "ray::run_training_job"


@pytest.fixture(scope="module")
def ray_head() -> Iterator[RayHead]:
    with RayHead(cpus=1) as head:
        yield head


@pytest.fixture(scope="module")
def factory(tmp_path_factory: pytest.TempPathFactory, ray_head: RayHead) -> Iterator[ServerFactory]:
    """The module's Ray servers, stopped before the head goes (`ray_head` is set up first,
    so torn down last): a server whose head has gone took 5 s to stop."""
    servers = ServerFactory(tmp_path_factory.mktemp("ray-training"))
    try:
        yield servers
    finally:
        servers.stop_all()


@pytest.fixture(scope="module")
def server(factory: ServerFactory, ray_head: RayHead) -> LiveServer:
    env = {
        "PANDR_RAY_ADDRESS": ray_head.address,
        "PANDR_MAX_JOBS": "2",
        "PANDR_CANCEL_GRACE_S": str(CANCEL_GRACE_S),
        **ray_head.client_env(),
    }
    return factory(env=env, start=False).start(READY_S)


@pytest.fixture(scope="module")
def dataset(server: LiveServer) -> str:
    return post_tiny_dataset(server.client(), "ray-training")


def job_row(server: LiveServer, job_id: int) -> tuple[str, int | None]:
    """(state, worker_pid) of the job, read from the server's SQLite file."""
    with sqlite3.connect(server.data_dir / "pandr.sqlite3") as db:
        return db.execute("SELECT state, worker_pid FROM jobs WHERE id = ?", (job_id,)).fetchone()


def ray_worker_of(server: LiveServer, head: RayHead, job_id: int, not_pid: int = 0) -> int:
    """The pid the job's Ray worker recorded (other than `not_pid`), once it has, checked to
    be a Ray task process of the head's session."""
    found: list[int] = []

    def recorded() -> bool:
        pid = job_row(server, job_id)[1]
        if pid is not None and pid != not_pid:
            found.append(pid)
        return bool(found)

    assert wait_until(recorded, 120, 0.1), f"job {job_id} got no worker: {job_row(server, job_id)}"
    pid = found[0]
    assert pid in session_members(head.process.pid), "the worker is not one of the head's"
    assert command_line(pid).startswith(RAY_TASK), command_line(pid)
    assert descendants(server.pid, f"pandr-job-{job_id}") == []  # no local worker
    return pid


def start_long_job(server: LiveServer, head: RayHead, dataset: str) -> tuple[dict, int]:
    """A job far longer than the test, and its Ray worker's pid once the worker has begun
    the job (recorded itself in the row): a kill from then on lands mid-job, and waiting
    for its training to report would only add the worker's data load and first steps."""
    job = server.client().submit_job(dataset, "pandr", preset="smoke", config=LONG_CONFIG)
    return job, ray_worker_of(server, head, job["id"])


def test_a_job_trains_as_a_ray_task(server, ray_head, dataset) -> None:
    client = server.client()
    job = client.submit_job(dataset, "pandr", seed=1, preset="smoke")
    worker = ray_worker_of(server, ray_head, job["id"])
    seen: list[dict] = []

    def midway() -> bool:
        now = client.get_job(job["id"])
        if now["state"] == "running" and now["losses"] and now["history"]:
            seen.append(now)
        return bool(seen) or now["state"] != "running"

    assert wait_until(midway, 240, 0.1)
    final = wait_for_job(client, job["id"])
    assert final["state"] == "succeeded", final
    assert seen, "no progress reached the job row while it ran"
    assert 0.0 < seen[0]["progress"]["fraction"] < 1.0, seen[0]["progress"]
    assert final["progress"]["fraction"] == 1.0 and final["losses"]
    assert set(final["history"]) == set(final["losses"])
    assert all(len(points) >= 2 for points in final["history"].values()), final["history"]
    model = client.get_model(final["model"])
    assert model["algorithm"] == "pandr" and model["job"] == job["id"]
    assert client.get_model_weights(model["id"])
    assert wait_until(lambda: is_gone(worker), 30), "the Ray worker outlived its task"


def test_a_killed_ray_worker_is_retried_then_interrupted(server, ray_head, dataset) -> None:
    job, first = start_long_job(server, ray_head, dataset)
    os.kill(first, signal.SIGKILL)
    second = ray_worker_of(server, ray_head, job["id"], not_pid=first)
    assert job_row(server, job["id"])[0] == "running", "the retry should carry the job on"
    os.kill(second, signal.SIGKILL)
    client = server.client()
    final = wait_for_job(client, job["id"], timeout_s=60)
    assert final["state"] == "interrupted", final
    assert "the Ray worker running the job died" in final["error"], final["error"]
    assert final["model"] is None
    assert job_files(server, job["id"]) == []


def test_cancel_stops_a_running_and_a_waiting_ray_task(server, ray_head, dataset) -> None:
    client = server.client()
    running = client.submit_job(dataset, "pandr", preset="smoke", config=LONG_CONFIG)
    # The second job is claimed (PANDR_MAX_JOBS=2) after the first, so its task goes to Ray
    # after the first one's (one runner thread claims and hands over in turn, and Ray leases
    # a function's tasks in order): it waits for the only CPU, which the first holds while
    # its worker starts and trains. Its cancel and grace run while that worker starts.
    waiting = client.submit_job(dataset, "pandr", seed=2, preset="smoke", config=LONG_CONFIG)
    assert wait_until(lambda: job_row(server, waiting["id"])[0] == "running", 30, 0.1)
    assert job_row(server, running["id"])[0] == "running"
    client.cancel_job(waiting["id"])
    cancelled = wait_for_job(client, waiting["id"], timeout_s=CANCEL_GRACE_S + 30)
    assert cancelled["state"] == "cancelled", cancelled
    assert f"stopped {CANCEL_GRACE_S:g} s after the cancel request" in cancelled["error"], (
        cancelled["error"]
    )
    # the first job trains (the worker obeys the cancel from its training loop)
    assert wait_until(lambda: bool(client.get_job(running["id"])["progress"]), 180, 0.2)
    worker = ray_worker_of(server, ray_head, running["id"])
    client.cancel_job(running["id"])
    obeyed = wait_for_job(client, running["id"], timeout_s=30)
    assert obeyed["state"] == "cancelled" and obeyed["error"] is None, obeyed
    assert wait_until(lambda: is_gone(worker), 30), "the cancelled task's worker lives on"
    assert job_row(server, waiting["id"])[1] is None, "the cancelled waiting task ran"


def test_a_stopped_or_killed_server_ends_its_ray_task(server, ray_head, dataset) -> None:
    """On the module's server (the last test here: it ends with the server stopped). The
    kill first, as the restart after it shows the job `interrupted`; the stop last, as the
    stopping server settles its job itself (no restart is needed to read it)."""
    job, worker = start_long_job(server, ray_head, dataset)
    server.kill()
    assert wait_until(lambda: is_gone(worker), 60), "the task outlived its killed server"
    server.start(READY_S)
    after = server.client().get_job(job["id"])
    assert after["state"] == "interrupted" and after["model"] is None, after
    job, worker = start_long_job(server, ray_head, dataset)
    server.stop()
    assert job_row(server, job["id"])[0] == "interrupted"
    assert wait_until(lambda: is_gone(worker), 30), "the task outlived its server's stop"
