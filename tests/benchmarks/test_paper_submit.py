"""The paper harness submits every seed's job before it waits for any (the seeds then train
side by side on a server with PANDR_MAX_JOBS > 1 or on Ray); a conservative algorithm's
jobs come last, after its tuning, which waits for a job of its own."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from benchmarks.paper.harness import CellStore, Harness, Plan


class RecordingApi:
    def __init__(self) -> None:
        self.submitted: list[tuple[str, int]] = []

    def list_jobs(self) -> list[dict[str, Any]]:
        return []

    def submit_job(self, dataset: str, algorithm: str, seed: int, **_: Any) -> dict[str, Any]:
        self.submitted.append((algorithm, seed))
        return {"id": len(self.submitted), "algorithm": algorithm, "seed": seed}


def smoke_plan(algorithms: tuple[str, ...], seeds_main: int, seeds_ablation: int) -> Plan:
    return Plan(
        domain="spaceship-charge",
        dataset="d",
        collect_preset="smoke",
        train_preset="smoke",
        algorithms=algorithms,
        seeds_main=seeds_main,
        seeds_ablation=seeds_ablation,
        tables=(),
        episodes=1,
        online_episodes=1,
        online_every=1,
        pca_probes=0,
        mode="smoke",
    )


def test_every_untuned_seed_is_submitted_before_the_tuning_waits(
    tmp_path: Path, monkeypatch
) -> None:
    plan = smoke_plan(("pandr", "pdvf", "pandr-c", "pandr-no-mi"), seeds_main=3, seeds_ablation=2)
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


def test_a_cached_tuning_is_rechosen_by_todays_rule(tmp_path: Path) -> None:
    """A tuning cell recorded under an older `choose` keeps its scores (rollouts) but not
    its choice: the harness re-derives it, so a rerun acts as a fresh run would."""
    from dataclasses import asdict

    from client.tuning import SMALL_GRID, choose

    plan = smoke_plan(("pandr-c",), seeds_main=1, seeds_ablation=1)
    cells = CellStore(tmp_path / "cells.jsonl")
    harness = Harness(RecordingApi(), plan, cells)
    rng = np.random.default_rng(0)
    base = rng.normal(size=12)
    # the last setting scores best; the second is steady and close, so today's rule picks it
    scores = [
        {**asdict(s), "mean_return": float(base.mean()), "returns": list(base)} for s in SMALL_GRID
    ]
    steady = base + 5.0 + rng.normal(scale=1.0, size=12)
    wobble = np.resize([1.0, -1.0], 12)  # the best's paired gap: mean 0.1, error about 0.3
    for i, returns in ((1, steady), (-1, steady + 0.1 + wobble)):
        scores[i] = {**scores[i], "returns": list(returns), "mean_return": float(returns.mean())}
    stale = SMALL_GRID[-1]
    cells.put(
        harness.tuning_key("pandr-c"),
        {
            "chosen": asdict(stale),
            "overrides": stale.overrides(),
            "scores": scores,
            "validation_variants": [12],
        },
    )
    tuned = harness.tuning("pandr-c")
    assert choose(scores, SMALL_GRID) == SMALL_GRID[1] != stale
    assert tuned["chosen"] == asdict(SMALL_GRID[1])
    assert tuned["overrides"] == SMALL_GRID[1].overrides()
    assert tuned["scores"] == scores
