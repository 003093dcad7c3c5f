"""The paper harness submits every seed's job before it waits for any (the seeds then train
side by side on a server with PANDR_MAX_JOBS > 1 or on Ray); a conservative algorithm's
jobs come last, after its tuning, which waits for a job of its own."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from benchmarks.paper.harness import CellStore, Harness, Plan


class RecordingApi:
    def __init__(self) -> None:
        self.submitted: list[tuple[str, int]] = []

    def list_jobs(self) -> list[dict[str, Any]]:
        return []

    def submit_job(self, dataset: str, algorithm: str, seed: int, **_: Any) -> dict[str, Any]:
        self.submitted.append((algorithm, seed))
        return {"id": len(self.submitted), "algorithm": algorithm, "seed": seed}


def test_every_untuned_seed_is_submitted_before_the_tuning_waits(
    tmp_path: Path, monkeypatch
) -> None:
    plan = Plan(
        domain="spaceship-charge",
        dataset="d",
        collect_preset="smoke",
        train_preset="smoke",
        algorithms=("pandr", "pdvf", "pandr-c", "pandr-no-mi"),
        seeds_main=3,
        seeds_ablation=2,
        tables=(),
        episodes=1,
        online_episodes=1,
        online_every=1,
        pca_probes=0,
        mode="smoke",
    )
    api = RecordingApi()
    harness = Harness(api, plan, CellStore(tmp_path / "cells.jsonl"))
    before_tuning: list[list[tuple[str, int]]] = []

    def tuning(algorithm: str) -> dict[str, Any]:
        before_tuning.append(list(api.submitted))
        return {"overrides": {}, "validation_variants": []}

    monkeypatch.setattr(harness, "tuning", tuning)
    jobs = harness.submit_missing()
    untuned = {(a, s) for a, s in plan.runs() if a != "pandr-c"}
    assert set(before_tuning[0]) == untuned
    assert sorted(jobs) == sorted(plan.runs()) == sorted(api.submitted)
    assert api.submitted[len(untuned) :] == [("pandr-c", s) for s in range(3)]
