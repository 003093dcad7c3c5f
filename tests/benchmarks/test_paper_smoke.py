"""benchmarks/paper.py --smoke against a live server: structure, consistency, resumption."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.paper import scores
from benchmarks.paper.harness import Seeds
from client import rollout
from shared.domains import get_domain, make_env
from shared.policy import actor_from_safetensors
from tests.integration.conftest import DOMAIN

REPO = Path(__file__).resolve().parents[2]
SPEC = get_domain(DOMAIN)
VARIANTS = [str(v) for v in SPEC.test_variants]
ALGORITHMS = {"pandr", "pdvf", "pandr-no-mi"}


def _paper(url: str, dataset: str, root: Path) -> subprocess.CompletedProcess[str]:
    command = [sys.executable, "benchmarks/paper.py", "--domain", DOMAIN, "--smoke",
               "--server", url, "--dataset", dataset, "--state-dir", str(root / "state"),
               "--results-dir", str(root / "results"), "--doc", str(root / "docs" / "results.md")]
    env = {**os.environ, "PANDR_CACHE_DIR": str(root / "cache")}
    return subprocess.run(command, cwd=REPO, env=env, capture_output=True, text=True,
                          timeout=300)


def _finite_stats(entry: dict[str, Any]) -> None:
    assert math.isfinite(entry["mean"]) and math.isfinite(entry["std"])
    assert set(entry["per_variant"]) == set(VARIANTS)
    for cell in entry["per_variant"].values():
        assert math.isfinite(cell["mean"]) and math.isfinite(cell["std"])


@pytest.fixture(scope="module")
def smoke_run(live_server, smoke_dataset, smoke_models, tmp_path_factory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("paper-smoke")
    first = _paper(live_server.url, smoke_dataset, root)
    assert first.returncode == 0, first.stderr[-4000:]
    results = json.loads((root / "results" / f"{DOMAIN}.json").read_text())
    second = _paper(live_server.url, smoke_dataset, root)
    assert second.returncode == 0, second.stderr[-4000:]
    again = json.loads((root / "results" / f"{DOMAIN}.json").read_text())
    return {"root": root, "first": results, "second": again}


def test_results_have_the_documented_structure(smoke_run) -> None:
    results = smoke_run["first"]
    assert results["domain"] == DOMAIN and results["mode"] == "smoke"
    assert set(results["algorithms"]) == ALGORITHMS
    for name, entry in results["algorithms"].items():
        assert entry["seeds"] == [0], name
        _finite_stats(entry["zero_shot"])
        _finite_stats(entry["online"])
        assert entry["online"]["extra_episodes"] == (2 if name == "pdvf" else 101)
        for selection in ("zero_shot", "online"):
            assert math.isfinite(entry["scores"][selection]["normalised"]["mean"])
    base = results["baselines"]
    for name in ("oracle", "probe", "random"):
        _finite_stats(base[name])
    train = base["train_collectors"]
    assert train["best"] >= train["mean"]
    assert len(train["per_collector"]) == len(SPEC.train_variants)
    assert math.isfinite(base["headroom"]["gap"])
    pandr = results["algorithms"]["pandr"]
    assert list(pandr["ga_steps"]["online"]) == ["10", "20", "50", "100", "200"]
    every = pandr["eval_every"]["K"]
    assert list(every) == ["1", "2", "5", "10", "20", "last"]
    assert [every[k]["extra_episodes"] for k in every] == [201, 101, 41, 21, 11, 0]
    assert "ga_steps" not in results["algorithms"]["pdvf"]
    assert {p["variant"] for p in results["z_e"]["pandr"]["points"]} == {
        v.id for v in SPEC.variants}
    assert results["run"]["cells_computed"] > 0


def test_scores_follow_from_the_reported_means(smoke_run) -> None:
    results = smoke_run["first"]
    base = results["baselines"]
    oracle, random_ = base["oracle"]["mean"], base["random"]["mean"]
    train = base["train_collectors"]["mean"]
    for entry in results["algorithms"].values():
        for selection in ("zero_shot", "online"):
            mean = entry[selection]["mean"]
            assert mean == pytest.approx(np.mean(
                [entry[selection]["per_variant"][v]["mean"] for v in VARIANTS]))
            scores = entry["scores"][selection]
            assert scores["normalised"]["mean"] == pytest.approx(
                (mean - random_) / (oracle - random_))
            assert scores["captured"]["mean"] == pytest.approx((mean - train) / (oracle - train))


def test_a_second_invocation_recomputes_nothing(smoke_run) -> None:
    first, second = smoke_run["first"], smoke_run["second"]
    assert second["run"]["cells_computed"] == 0
    assert second["run"]["cells_reused"] == first["run"]["cells_total"]
    assert second["run"]["invocations"] == 2
    assert second["algorithms"] == first["algorithms"]
    assert second["baselines"] == first["baselines"]


def test_doc_and_plots_are_written(smoke_run) -> None:
    docs = smoke_run["root"] / "docs"
    text = (docs / "results.md").read_text()
    assert f"## {DOMAIN}" in text and "Smoke run" in text and "0.77-0.82" in text
    for suffix in ("bars", "ga-steps", "z_e"):
        png = docs / "results" / f"{DOMAIN}-{suffix}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"results/{DOMAIN}-{suffix}.png" in text


def test_the_oracle_baseline_matches_a_plain_rollout(live_server, smoke_run) -> None:
    """The lockstep evaluator against client.rollout.evaluate, on the real collector."""
    client = live_server.client()
    dataset = smoke_run["first"]["dataset"]
    variant = SPEC.test_variants[0]
    (policy,) = [p for p in client.list_policies(DOMAIN)
                 if p["name"] == f"{dataset}/collector-v{variant}"]
    actor = actor_from_safetensors(client.get_policy_weights(policy["id"]), policy["architecture"])
    returns = rollout.evaluate(lambda: make_env(DOMAIN, variant), actor,
                               Seeds.evaluation(variant, 2))
    reported = smoke_run["first"]["baselines"]["oracle"]["per_variant"][str(variant)]["mean"]
    assert reported == pytest.approx(np.mean(returns), rel=1e-12)


def test_zero_shot_after_100_steps_is_what_adapt_answers(live_server, smoke_run) -> None:
    """z_pi after N steps is derived from one 200-step answer; the server agrees."""
    cells = {}
    for line in (smoke_run["root"] / "state" / "cells.jsonl").read_text().splitlines():
        row = json.loads(line)
        cells[row["key"]] = row["value"]
    variant = SPEC.test_variants[1]
    model = smoke_run["first"]["algorithms"]["pandr"]["models"]["0"]
    (key,) = [k for k in cells if k.startswith("adapt|pandr/s0/")
              and k.endswith(f"|v{variant}|steps200|init-policies")]
    cell = cells[key]
    starts = rollout.initial_states(lambda: make_env(DOMAIN, variant), Seeds.starts(variant))
    answer = live_server.client().adapt(model, starts, z_e=cell["z_e"], domain=DOMAIN,
                                        steps=100, record_every=100, init="policies", seed=0)
    chosen = cell["candidates"][scores.best_predicted(cell["candidates"], 100)]
    assert answer["z_pi"] == chosen["z_pi"]
    assert answer["step"] == chosen["step"]
