"""Two replicas, one store: two `server serve` processes on one Postgres database and one
data dir (the checkpoints' shared volume), started together (both migrate at once).

Training jobs submitted to both, alternately, each run exactly once: every job succeeds,
each ran in a worker of one server only (both servers ran some), and each left one model
row and one checkpoint. `/adapt` answers the same from both, and each sees the other's
writes.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import httpx
import numpy as np
import pytest

from benchmarks.postgres import PostgresCluster
from client.api import http_client
from tests import oneshot
from tests.conftest import LiveServer
from tests.integration.conftest import FINAL_STATES, post_tiny_dataset
from tests.integration.processes import below, children_by_parent, process_name

pytestmark = pytest.mark.slow

DATASET = "replicas"
JOBS = 4


def start_together(servers: list[LiveServer]) -> None:
    errors: list[BaseException] = []

    def start(server: LiveServer) -> None:
        try:
            server.start()
        except BaseException as error:  # noqa: BLE001 - re-raised below
            errors.append(error)

    threads = [threading.Thread(target=start, args=(server,)) for server in servers]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    if errors:
        raise errors[0]


@pytest.fixture
def replicas(postgres: PostgresCluster, tmp_path: Path) -> Iterator[list[LiveServer]]:
    env = {"PANDR_DATABASE_URL": postgres.create_database("replicas")}
    data_dir = tmp_path / "shared-data"
    servers = [LiveServer(data_dir, env) for _ in range(2)]
    for index, server in enumerate(servers):
        server.log_path = tmp_path / f"replica-{index}.log"
    try:
        start_together(servers)
        yield servers
    finally:
        for server in servers:
            server.stop()
            server.close_clients()


def named_below(servers: list[LiveServer]) -> dict[str, set[int]]:
    """Process name -> the indices of the servers with a process of that name below them,
    from one read of /proc for all the servers (the watch below polls every 50 ms while
    the jobs train)."""
    tree = children_by_parent()
    found: dict[str, set[int]] = {}
    for index, server in enumerate(servers):
        for child in below(server.process.pid, tree):
            found.setdefault(process_name(child), set()).add(index)
    return found


def run_jobs_watching_workers(
    servers: list[LiveServer], timeout_s: float = 300
) -> tuple[list[dict], dict[int, set[int]]]:
    """Submit JOBS jobs alternately to the servers, wait for all; which server's worker
    processes ran which job (seen in /proc while they run)."""
    ids = []
    for index in range(JOBS):
        with servers[index % 2].client() as client:
            ids.append(client.submit_job(DATASET, "pandr", seed=index, preset="smoke")["id"])
    ran_in: dict[int, set[int]] = {job_id: set() for job_id in ids}
    deadline = time.monotonic() + timeout_s
    with http_client(timeout=30) as http:
        while time.monotonic() < deadline:
            running = named_below(servers)
            for job_id in ids:
                ran_in[job_id] |= running.get(f"pandr-job-{job_id}", set())
            listed = {job["id"]: job for job in http.get(f"{servers[0].url}/jobs").json()}
            jobs = [listed[job_id] for job_id in ids]
            if all(job["state"] in FINAL_STATES for job in jobs):
                return jobs, ran_in
            time.sleep(0.05)
    raise AssertionError(f"jobs did not finish in {timeout_s} s: {jobs}")


def test_two_replicas_share_one_store(replicas: list[LiveServer]) -> None:
    first, second = replicas
    started = time.perf_counter()
    with first.client() as client:
        post_tiny_dataset(client, DATASET)
    jobs, ran_in = run_jobs_watching_workers(replicas)
    print(
        f"{JOBS} jobs on two replicas in {time.perf_counter() - started:.1f} s; "
        f"ran in server: {ran_in}"
    )
    assert [job["state"] for job in jobs] == ["succeeded"] * JOBS, jobs
    # Exactly once: each job in one server's worker, one model row, one checkpoint.
    assert all(len(servers) == 1 for servers in ran_in.values()), ran_in
    assert {next(iter(s)) for s in ran_in.values()} == {0, 1}, "one replica ran every job"
    with first.client() as client, second.client() as other:
        models = client.list_models(dataset=DATASET)
        assert sorted(m["job"] for m in models) == sorted(job["id"] for job in jobs)
        assert other.list_models(dataset=DATASET) == models
        assert other.list_jobs() == client.list_jobs()
    checkpoints = first.data_dir / "checkpoints"
    for job in jobs:
        files = sorted(p.name for p in checkpoints.glob(f"model-{job['id']}-*.safetensors"))
        assert len(files) == 1, (job["id"], files)
    assert_adapt_answers_alike(replicas, [m["id"] for m in models[:2]])
    for server in replicas:
        assert "Traceback" not in server.log(), server.log()


def post_to_each(replicas: list[LiveServer], path: str, body: dict) -> list[httpx.Response]:
    """The same request to every replica, at once: a server's first /adapt loads torch
    and the model (seconds), and the replicas do that side by side."""
    with ThreadPoolExecutor(len(replicas)) as pool:
        futures = [
            pool.submit(oneshot.post, f"{server.url}{path}", json=body, timeout=60)
            for server in replicas
        ]
        return [future.result() for future in futures]


def assert_adapt_answers_alike(replicas: list[LiveServer], model_ids: list[int]) -> None:
    rng = np.random.default_rng(1)
    for model in model_ids:
        body = {
            "model": model,
            "z_e": rng.standard_normal(8).tolist(),
            "initial_states": [[2.5, 0.2], [1.0, -0.5]],
            "steps": 20,
            "starts": 4,
            "record_every": 5,
            "seed": 3,
        }
        answers = post_to_each(replicas, "/adapt", body)
        assert [a.status_code for a in answers] == [200, 200], [a.text for a in answers]
        first, second = (answer.json() for answer in answers)
        assert first.pop("adaptation") != second.pop("adaptation")
        assert first == second
        context = {
            "observations": [[0.1, 0.2]] * 5,
            "actions": [[0.0, 0.5]] * 5,
            "rewards": [0.5] * 5,
            "next_observations": [[0.2, 0.1]] * 5,
        }
        inferred = [
            oneshot.post(
                f"{server.url}/infer-context", timeout=60, json={"model": model, "context": context}
            ).json()
            for server in replicas
        ]
        assert inferred[0] == inferred[1]
    listed = [oneshot.get(f"{server.url}/adaptations").json() for server in replicas]
    assert listed[0] == listed[1] and len(listed[0]) == 2 * len(model_ids)
