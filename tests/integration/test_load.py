"""The load benchmark's short version: 8 rollout writers, one training job and 20
concurrent /adapt clients against the session's server for SECONDS. Zero errors, nothing
lost, and the job trained all along.

The window is short, so the job must train from its start: a job started and cancelled
first (`warm_job_runner`) leaves the server's forkserver up (it imports torch, seconds),
and the load's job then trains within a second instead of spending the window on that.
"""

from __future__ import annotations

import pytest

from benchmarks.live_server import LiveServer
from benchmarks.load import books_balance, run_load
from tests.integration.conftest import wait_for_job
from tests.integration.processes import wait_until

pytestmark = pytest.mark.slow

SECONDS = 5


def warm_job_runner(server: LiveServer, dataset: str) -> None:
    """Start a long job, cancel it once it reports training progress."""
    client = server.client()
    job = client.submit_job(
        dataset, "pandr", preset="smoke", config={"representation_steps": 1_000_000}
    )
    assert wait_until(lambda: bool(client.get_job(job["id"])["progress"]), 120)
    client.cancel_job(job["id"])
    assert wait_for_job(client, job["id"], timeout_s=60)["state"] == "cancelled"


def test_seconds_of_load_lose_nothing(live_server, smoke_dataset, smoke_models) -> None:
    model = smoke_models["pandr"]["model"]
    warm_job_runner(live_server, smoke_dataset)
    log_before = len(live_server.log())
    report = run_load(live_server.url, None, smoke_dataset, model, SECONDS, writers=8, adapters=20)
    print(report)  # the figures, for the log of the run
    assert report["writes"]["errors"] == 0, report["writes"]["first_errors"]
    assert report["adapt"]["errors"] == 0, report["adapt"]["first_errors"]
    assert report["writes"]["requests"] >= 8 and report["adapt"]["requests"] >= 20
    assert report["episodes_posted"] == report["writes"]["requests"] * 4
    assert report["episodes_stored"] == report["episodes_listed"] == report["episodes_posted"]
    assert report["episodes_lost"] == report["episodes_unexpected"] == 0
    assert report["duplicate_ids"] == 0
    assert report["adaptations_recorded"] == report["adaptations_answered"]
    assert report["training_job"]["state_at_end"] == "running"
    # it trained (and wrote its progress) during the window, beside the writers
    assert report["training_job"]["progress_at_end"], report["training_job"]
    assert report["training_job"]["final_state"] == "cancelled"
    assert report["adapt"]["p99_ms"] is not None
    assert books_balance(report)
    log = live_server.log()[log_before:]  # what the server logged during this run
    assert "database is locked" not in log and "Traceback" not in log
