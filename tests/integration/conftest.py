"""Fixtures shared by the end-to-end tests: a smoke dataset and trained smoke models."""

from __future__ import annotations

import subprocess
import sys
import time

import pytest

DOMAIN = "spaceship-charge"
SMOKE_DATASET = "e2e-spaceship-smoke"
FINAL_STATES = {"succeeded", "failed", "cancelled", "interrupted"}


def run_client(*args: str, timeout: float = 300) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "client.cli", *args], capture_output=True,
                          text=True, timeout=timeout)


def wait_for_job(client, job_id: int, timeout_s: float = 240) -> dict:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        job = client.get_job(job_id)
        if job["state"] in FINAL_STATES:
            return job
        time.sleep(0.3)
    raise AssertionError(f"job {job_id} did not finish in {timeout_s} s: {job}")


@pytest.fixture(scope="session")
def smoke_dataset(live_server) -> str:
    done = run_client("collect", "--domain", DOMAIN, "--preset", "smoke", "--dataset",
                      SMOKE_DATASET, "--server", live_server.url, "--quiet")
    assert done.returncode == 0, done.stdout + done.stderr
    return SMOKE_DATASET


@pytest.fixture(scope="session")
def smoke_models(live_server, smoke_dataset) -> dict[str, dict]:
    """One finished smoke model per algorithm name in ("pandr", "pdvf"), by job."""
    client = live_server.client()
    jobs = {algo: client.submit_job(smoke_dataset, algo, seed=0, preset="smoke")
            for algo in ("pandr", "pdvf")}
    return {algo: wait_for_job(client, job["id"]) for algo, job in jobs.items()}
