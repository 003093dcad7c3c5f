"""client.plots without a server: a job's history as a PNG drawn by matplotlib."""

from __future__ import annotations

import pytest

from client.plots import plot_job_history, stages

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def job(history: dict) -> dict:
    return {
        "id": 5,
        "state": "succeeded",
        "algorithm": "pandr",
        "dataset": "ds",
        "preset": "smoke",
        "seed": 0,
        "history": history,
    }


def test_one_panel_per_stage_in_training_order(tmp_path) -> None:
    curve = [{"step": s, "losses": {"a": 1.0 / s, "b": float(s)}} for s in range(5, 55, 5)]
    history = {
        "value": curve,
        "joint_pretraining": curve[:2],
        "representation": curve,
        "extra": curve[:1],
        "empty": [],
    }
    assert stages(history) == ["joint_pretraining", "representation", "value", "extra"]
    path = tmp_path / "out" / "curves.png"
    assert plot_job_history(job(history), path) == stages(history)
    data = path.read_bytes()
    assert data[:8] == PNG_SIGNATURE and b"Matplotlib" in data[:4096]


def test_no_history_is_a_value_error(tmp_path) -> None:
    for history in ({}, None, {"value": []}):
        with pytest.raises(ValueError, match="job 5 has no loss history yet"):
            plot_job_history(job(history), tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()
