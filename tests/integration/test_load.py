"""The load benchmark's 10-second version: 8 rollout writers, one training job and 20
concurrent /adapt clients against the session's server. Zero errors, nothing lost.
"""

from __future__ import annotations

import pytest

from benchmarks.load import books_balance, run_load

pytestmark = pytest.mark.slow

SECONDS = 10


def test_ten_seconds_of_load_lose_nothing(live_server, smoke_dataset, smoke_models) -> None:
    model = smoke_models["pandr"]["model"]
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
    assert report["training_job"]["final_state"] == "cancelled"
    assert report["adapt"]["p99_ms"] is not None
    assert books_balance(report)
    log = live_server.log()[log_before:]  # what the server logged during this run
    assert "database is locked" not in log and "Traceback" not in log
