"""kill -9 at the worst moments, on a real server started with a token:

- the server while a job trains (kill -9, and SIGTERM beside it; apart, the job's
  worker): the job ends `interrupted` (or `failed`), no model row, no checkpoint file of
  the job;
- the server in the middle of a large batch upload: after the restart the database
  passes its integrity check (SQLite's `PRAGMA integrity_check`, or amcheck on Postgres)
  and the batch is wholly present or wholly absent; its resend with the same
  Idempotency-Key is answered from the stored key where the batch is present and stores
  it where it is absent, so the batch ends stored once.

Every test runs on SQLite and on Postgres (`backend`). The jobs train on a small
synthetic dataset (2 train variants x 2 policies x 3 episodes, no collection), configured
to train far longer than the tests wait. A killed collector worker, a client-side crash,
is tests/integration/test_collector_crash.py's.
"""

from __future__ import annotations

import os
import secrets
import signal
import threading
import time
from collections.abc import Iterator

import httpx
import numpy as np
import pytest

from benchmarks.ingest import random_episode
from client.api import PandrClient
from shared.codec import CONTENT_TYPE, encode_episodes
from shared.domains import get_domain
from tests import oneshot
from tests.conftest import Backend, LiveServer, one_server
from tests.integration.conftest import job_files, post_tiny_dataset, wait_for_job
from tests.integration.processes import descendants, is_gone, wait_until

pytestmark = pytest.mark.slow

TOKEN = f"crash-{secrets.token_hex(16)}"
COLLECTED = "crash-collect"
LONG_CONFIG = {"representation_steps": 200_000}


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory, backend: Backend) -> Iterator[LiveServer]:
    yield from one_server(tmp_path_factory.mktemp("crashes"), {"PANDR_TOKEN": TOKEN}, backend)


def client_of(server: LiveServer) -> PandrClient:
    return server.client(token=TOKEN)


@pytest.fixture(scope="module")
def collected(server: LiveServer) -> str:
    return post_tiny_dataset(client_of(server), COLLECTED)


def worker_of(server: LiveServer, job_id: int) -> int:
    pids: list[int] = []
    assert wait_until(
        lambda: bool(pids.extend(descendants(server.process.pid, f"pandr-job-{job_id}")) or pids),
        30,
    )
    return pids[0]


def start_long_job(server: LiveServer) -> dict:
    client = client_of(server)
    job = client.submit_job(COLLECTED, "pandr", preset="smoke", config=LONG_CONFIG)
    assert wait_until(lambda: client.get_job(job["id"])["state"] == "running", 60)
    # Past the data load: the worker has reported training progress.
    assert wait_until(lambda: bool(client.get_job(job["id"])["progress"]), 120)
    return job


# First of the training tests: the server's forkserver (which imports torch, seconds) that
# this job's worker came from is still up for the next test's job; the next two restart
# the server, and each of their jobs waits for a new one.
def test_kill_9_of_a_training_worker(server, collected) -> None:
    job = start_long_job(server)
    os.kill(worker_of(server, job["id"]), signal.SIGKILL)
    client = client_of(server)
    final = wait_for_job(client, job["id"], timeout_s=30)
    assert final["state"] == "failed", final
    assert "worker exited with code -9" in final["error"]
    assert final["model"] is None
    assert client.list_models(dataset=COLLECTED) == []
    assert job_files(server, job["id"]) == []


@pytest.mark.parametrize("stop", ["kill", "stop"])
def test_the_server_stopped_during_training_leaves_the_job_interrupted(
    server, collected, stop: str
) -> None:
    """kill -9 (no shutdown handler), or SIGTERM (uvicorn's shutdown runs)."""
    job = start_long_job(server)
    worker = worker_of(server, job["id"])
    getattr(server, stop)()
    # The orphaned worker notices that its server is gone and stops on its own.
    assert wait_until(lambda: is_gone(worker), 30), "the worker outlived its server"
    server.start()
    client = client_of(server)
    after = client.get_job(job["id"])
    assert after["state"] == "interrupted", after
    assert after["model"] is None
    assert client.list_models(dataset=COLLECTED) == []
    assert job_files(server, job["id"]) == []


UPLOAD_DOMAIN = "swimmer-fluid"
UPLOAD_EPISODES = 300  # about 26 MB of float64 arrays: a request that takes a while
KILL_AT = (0.5, 0.8, 0.95)  # fractions of a whole upload's time


def big_batch() -> bytes:
    spec = get_domain(UPLOAD_DOMAIN)
    rng = np.random.default_rng(7)
    steps = spec.episode_length
    return encode_episodes(
        [random_episode(rng, spec, steps, variant=0, seed=i) for i in range(UPLOAD_EPISODES)]
    )


def post_batch(
    server: LiveServer, dataset: str, body: bytes, key: str | None = None
) -> httpx.Response:
    headers = {"Content-Type": CONTENT_TYPE, "Authorization": f"Bearer {TOKEN}"}
    if key is not None:
        headers["Idempotency-Key"] = key
    return oneshot.post(
        f"{server.url}/datasets/{dataset}/episodes", content=body, timeout=120, headers=headers
    )


def upload_and_kill(
    server: LiveServer, dataset: str, body: bytes, delay_s: float, key: str
) -> list[int | str]:
    """Post `body` in a thread, SIGKILL the server `delay_s` later; the client's answer."""
    answers: list[int | str] = []

    def upload() -> None:
        try:
            answers.append(post_batch(server, dataset, body, key).status_code)
        except httpx.TransportError as error:
            answers.append(type(error).__name__)

    thread = threading.Thread(target=upload)
    thread.start()
    time.sleep(delay_s)
    server.kill()
    thread.join(60)
    return answers


def test_kill_9_during_a_batch_upload_leaves_all_or_nothing(server, backend: Backend) -> None:
    body = big_batch()
    client = client_of(server)
    client.create_dataset("upload-whole", UPLOAD_DOMAIN)
    started = time.perf_counter()
    assert post_batch(server, "upload-whole", body).status_code == 201
    whole_s = time.perf_counter() - started
    outcomes = {}
    for fraction in KILL_AT:
        dataset = f"upload-killed-{int(fraction * 100)}"
        client_of(server).create_dataset(dataset, UPLOAD_DOMAIN)
        key = f"kill-{int(fraction * 100)}-{secrets.token_hex(8)}"
        answers = upload_and_kill(server, dataset, body, fraction * whole_s, key)
        server.start()
        backend.check_integrity(server)
        stored = client_of(server).dataset_summary(dataset)["episodes"]
        assert stored in (0, UPLOAD_EPISODES), (fraction, stored)
        if answers == [201]:
            assert stored == UPLOAD_EPISODES, "an acknowledged batch was lost"
        listed = len(client_of(server).list_episodes(dataset, limit=10_000)["episodes"])
        assert listed == stored
        # the resend after the crash: the key went in with the batch or not at all
        resent = post_batch(server, dataset, body, key)
        assert resent.status_code == 201, resent.text
        assert (resent.headers.get("idempotent-replayed") == "true") == (stored > 0)
        assert client_of(server).dataset_summary(dataset)["episodes"] == UPLOAD_EPISODES
        outcomes[fraction] = (answers, stored)
    print(f"whole upload {whole_s:.2f} s; killed at fraction -> (answer, stored): {outcomes}")
    assert client_of(server).dataset_summary("upload-whole")["episodes"] == UPLOAD_EPISODES
