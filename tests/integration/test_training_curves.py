"""Training curves end to end: a finished job's loss history on GET /jobs/{id}, and
`client jobs ID --plot FILE` drawing it with matplotlib."""

from __future__ import annotations

import pytest

from shared.training_schemas import HISTORY_POINTS
from tests.integration.conftest import invoke_client

pytestmark = pytest.mark.slow

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
STAGES = ["joint_pretraining", "representation", "value"]


def test_a_finished_job_keeps_its_loss_history(live_server, smoke_models) -> None:
    job = live_server.client().get_job(smoke_models["pandr"]["id"])
    history = job["history"]
    assert list(history) == STAGES  # pandr (max MI) pre-trains first
    assert "history" not in job["progress"]
    for stage in STAGES:
        steps = [point["step"] for point in history[stage]]
        assert 1 <= len(steps) <= HISTORY_POINTS
        assert steps == sorted(set(steps)), f"{stage}: steps in order"
        # the stage's final losses close its curve
        assert history[stage][-1]["losses"] == job["losses"][stage]
    listed = live_server.client().list_jobs()
    assert listed and all(row["history"] is None for row in listed), "the list leaves it out"


def test_client_jobs_plot_writes_a_png(live_server, smoke_models, tmp_path) -> None:
    job_id = smoke_models["pandr-c"]["id"]
    png = tmp_path / "plots" / "curves.png"
    done = invoke_client(
        "jobs", str(job_id), "--plot", str(png), "--json", "--server", live_server.url
    )
    assert done.returncode == 0, done.stderr
    assert f"wrote {png}" in done.stderr
    data = png.read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert b"Matplotlib" in data[:4096], "matplotlib's Software tag in the PNG's text chunk"
    assert '"history"' in done.stdout
