"""`python -m benchmarks.paper --smoke` against a live server: structure, consistency,
resumption, and the per-model baselines, ranking diagnostics and interval estimates."""

from __future__ import annotations

import json
import logging
import math
import signal
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from benchmarks.paper import scores
from benchmarks.paper.cli import main as paper_main
from benchmarks.paper.harness import Seeds
from client import rollout
from client.tuning import SMALL_GRID, choose
from shared.domains import get_domain, make_env
from shared.policy import actor_from_safetensors
from tests.integration.conftest import DOMAIN

pytestmark = pytest.mark.slow

SPEC = get_domain(DOMAIN)
VARIANTS = [str(v) for v in SPEC.test_variants]
ALGORITHMS = {"pandr", "pdvf", "pandr-no-mi", "pandr-c"}
BOOTSTRAP_REPS = (
    50  # the intervals' structure, not their precision: each run's statistics 4x faster
)


def _paper(url: str, dataset: str, root: Path) -> int:
    """`python -m benchmarks.paper --smoke ...`, in this process (an interpreter's start and
    imports less per run), its logging setup and SIGTERM handler put back afterwards."""
    argv = [
        "--domain",
        DOMAIN,
        "--smoke",
        "--server",
        url,
        "--dataset",
        dataset,
        "--state-dir",
        str(root / "state"),
        "--bootstrap-reps",
        str(BOOTSTRAP_REPS),
        "--results-dir",
        str(root / "results"),
        "--doc",
        str(root / "docs" / "results.md"),
    ]
    logger = logging.getLogger()
    handlers, level, sigterm = logger.handlers[:], logger.level, signal.getsignal(signal.SIGTERM)
    try:
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("PANDR_CACHE_DIR", str(root / "cache"))
            return paper_main(argv)
    finally:
        for handler in set(logger.handlers) - set(handlers):
            handler.close()
        logger.handlers[:], logger.level = handlers, level
        signal.signal(signal.SIGTERM, sigterm)


def _finite_stats(entry: dict[str, Any]) -> None:
    assert math.isfinite(entry["mean"]) and math.isfinite(entry["std"])
    assert set(entry["per_variant"]) == set(VARIANTS)
    for cell in entry["per_variant"].values():
        assert math.isfinite(cell["mean"]) and math.isfinite(cell["std"])


@pytest.fixture(scope="module")
def smoke_run(live_server, smoke_dataset, smoke_models, tmp_path_factory) -> dict[str, Any]:
    root = tmp_path_factory.mktemp("paper-smoke")
    assert _paper(live_server.url, smoke_dataset, root) == 0
    results = json.loads((root / "results" / f"{DOMAIN}.json").read_text())
    assert _paper(live_server.url, smoke_dataset, root) == 0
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
        v.id for v in SPEC.variants
    }
    assert results["run"]["cells_computed"] > 0


def test_scores_follow_from_the_reported_means(smoke_run) -> None:
    results = smoke_run["first"]
    base = results["baselines"]
    oracle, random_ = base["oracle"]["mean"], base["random"]["mean"]
    train = base["train_collectors"]["mean"]
    for entry in results["algorithms"].values():
        for selection in ("zero_shot", "online"):
            mean = entry[selection]["mean"]
            assert mean == pytest.approx(
                np.mean([entry[selection]["per_variant"][v]["mean"] for v in VARIANTS])
            )
            scores = entry["scores"][selection]
            assert scores["normalised"]["mean"] == pytest.approx(
                (mean - random_) / (oracle - random_)
            )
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
    assert "## Headline: adapting against picking" in text
    for suffix in ("bars", "ga-steps", "z_e", "intervals"):
        png = docs / "results" / f"{DOMAIN}-{suffix}.png"
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert f"results/{DOMAIN}-{suffix}.png" in text


def test_the_oracle_baseline_matches_a_plain_rollout(live_server, smoke_run) -> None:
    """The lockstep evaluator against client.rollout.evaluate, on the real collector."""
    client = live_server.client()
    dataset = smoke_run["first"]["dataset"]
    variant = SPEC.test_variants[0]
    (policy,) = [
        p for p in client.list_policies(DOMAIN) if p["name"] == f"{dataset}/collector-v{variant}"
    ]
    actor = actor_from_safetensors(client.get_policy_weights(policy["id"]), policy["architecture"])
    returns = rollout.evaluate(
        lambda: make_env(DOMAIN, variant), actor, Seeds.evaluation(variant, 2)
    )
    reported = smoke_run["first"]["baselines"]["oracle"]["per_variant"][str(variant)]["mean"]
    assert reported == pytest.approx(np.mean(returns), rel=1e-12)


def _cells(smoke_run) -> dict[str, Any]:
    cells = {}
    for line in (smoke_run["root"] / "state" / "cells.jsonl").read_text().splitlines():
        row = json.loads(line)
        cells[row["key"]] = row["value"]
    return cells


def test_zero_shot_after_100_steps_is_what_adapt_answers(live_server, smoke_run) -> None:
    """z_pi after N steps is derived from one 200-step answer; the server agrees."""
    cells = _cells(smoke_run)
    variant = SPEC.test_variants[1]
    model = smoke_run["first"]["algorithms"]["pandr"]["models"]["0"]
    (key,) = [
        k
        for k in cells
        if k.startswith("adapt|pandr/s0/") and k.endswith(f"|v{variant}|steps200|init-policies")
    ]
    cell = cells[key]
    starts = rollout.initial_states(lambda: make_env(DOMAIN, variant), Seeds.starts(variant))
    answer = live_server.client().adapt(
        model,
        starts,
        z_e=cell["z_e"],
        domain=DOMAIN,
        steps=100,
        record_every=100,
        init="policies",
        seed=0,
    )
    chosen = cell["candidates"][scores.best_predicted(cell["candidates"], 100)]
    assert answer["z_pi"] == chosen["z_pi"]
    assert answer["step"] == chosen["step"]


def _train_returns(live_server, smoke_run) -> dict[int, dict[str, float]]:
    """Each train collector's mean evaluation return per test variant, from the cells."""
    cells = _cells(smoke_run)
    dataset = smoke_run["first"]["dataset"]
    out = {}
    for policy in live_server.client().list_policies(DOMAIN):
        name = policy["name"] or ""
        if (
            name.startswith(f"{dataset}/collector-v")
            and int(name.rsplit("v", 1)[1]) in SPEC.train_variants
        ):
            sha = policy["weights_sha256"][:16]
            out[policy["id"]] = {
                v: float(np.mean(cells[f"ret|policy:{sha}|v{v}|eval2"])) for v in VARIANTS
            }
    return out


def test_model_baselines_pick_train_collectors(live_server, smoke_run) -> None:
    results = smoke_run["first"]
    train = _train_returns(live_server, smoke_run)
    assert set(train) == {int(c) for c in results["baselines"]["train_collectors"]["per_collector"]}
    cells = _cells(smoke_run)
    for name, entry in results["algorithms"].items():
        own = entry["baselines"]
        for baseline in ("v_ranked", "decoded_0", "equal_budget"):
            _finite_stats(own[baseline])
        assert own["equal_budget"]["extra_episodes"] == entry["online"]["extra_episodes"]
        assert own["v_ranked"]["extra_episodes"] == 0
        model = entry["models"]["0"]
        for v in VARIANTS:
            (rank_key,) = [
                k
                for k in cells
                if k.startswith(f"rank|{name}/s0/m{model}-") and k.endswith(f"|v{v}")
            ]
            rank = cells[rank_key]
            predicted = dict(zip(rank["policies"], rank["predicted"], strict=True))
            top = max(predicted, key=lambda p: (predicted[p], -p))
            picked = own["v_ranked"]["policies"]["0"][v]
            assert picked == top and picked in train
            assert own["v_ranked"]["per_variant"][v]["mean"] == pytest.approx(train[picked][v])
            if entry["method"] == "gradient_ascent":  # the server's own step-0 pick agrees
                assert rank["server_pick"] == top
                assert rank["server_predicted"] == pytest.approx(predicted[top], rel=1e-5)
            budget_pick = own["equal_budget"]["policies"]["0"][v]
            assert own["equal_budget"]["per_variant"][v]["mean"] == pytest.approx(
                train[budget_pick][v]
            )
            if entry["online"]["extra_episodes"] < len(train):  # only V's top ones tried
                order = sorted(predicted, key=lambda p: (-predicted[p], p))
                assert budget_pick in order[: int(entry["online"]["extra_episodes"])]
            best = results["baselines"]["train_collectors"]["per_variant"][v]["best"]
            assert own["v_ranked"]["per_variant"][v]["mean"] <= best + 1e-9


def test_ranking_diagnostics(smoke_run) -> None:
    results = smoke_run["first"]
    base = results["baselines"]
    span = base["oracle"]["mean"] - base["random"]["mean"]
    for entry in results["algorithms"].values():
        rho = entry["ranking"]["spearman"]
        assert rho["n"] + rho["undefined"] == len(VARIANTS)
        for v in VARIANTS:
            value = rho["per_seed_variant"]["0"][v]
            assert value is None or -1.0 <= value <= 1.0
        gaps = entry["ranking"]["exploitation_gap"]
        predicted = entry["ranking"]["predicted"]
        for v in VARIANTS:
            expected = (
                predicted["zero_shot"]["0"][v] - entry["zero_shot"]["per_seed_variant"]["0"][v]
            ) / span
            assert gaps["zero_shot"]["per_seed_variant"]["0"][v] == pytest.approx(expected)
        steps = {f"ga:{n}" for n in (10, 20, 50, 100, 200)}
        assert steps <= set(gaps) if "ga_steps" in entry else not steps & set(gaps)


def test_interval_estimates(smoke_run) -> None:
    found = smoke_run["first"]["statistics"]
    assert found["reps"] == BOOTSTRAP_REPS and set(found["algorithms"]) == ALGORITHMS
    for per in found["algorithms"].values():
        for selection in ("zero_shot", "online", "v_ranked", "decoded_0", "equal_budget"):
            row = per[selection]
            assert (row["runs"], row["tasks"]) == (1, len(VARIANTS))
            for metric in ("mean", "iqm"):
                cell = row[metric]
                assert cell["low"] - 1e-12 <= cell["point"] <= cell["high"] + 1e-12
        assert set(per["differences"]) == {
            "zero_shot-v_ranked",
            "zero_shot-decoded_0",
            "online-equal_budget",
        }
    pandr = found["algorithms"]["pandr"]
    normalised = smoke_run["first"]["algorithms"]["pandr"]["scores"]["zero_shot"]["normalised"]
    assert pandr["zero_shot"]["mean"]["point"] == pytest.approx(normalised["mean"])
    for selection in ("zero_shot", "online"):
        p = found["probability_of_improvement"]["pandr>pdvf"][selection]
        assert 0.0 <= p["low"] <= p["point"] <= p["high"] <= 1.0
        q = found["probability_of_improvement"]["pdvf>pandr"][selection]
        assert p["point"] + q["point"] == pytest.approx(1.0)


def test_conservative_models_are_tuned_on_train_variants_and_fall_back(smoke_run) -> None:
    results = smoke_run["first"]
    tuning = results["tuning"]["pandr-c"]
    held = tuning["validation_variants"]
    assert held and set(held) <= set(SPEC.train_variants)
    assert not set(held) & set(SPEC.test_variants)
    assert set(tuning["overrides"]) == {
        "adapt_kappa",
        "adapt_radius",
        "adapt_steps",
        "adapt_lr",
        "adapt_act",
        "adapt_pool",
        "adapt_mixture_embedding",
    }
    chosen = choose(tuning["scores"], SMALL_GRID)
    assert chosen.overrides() == tuning["overrides"]
    entry = results["algorithms"]["pandr-c"]
    assert math.isfinite(entry["zero_shot"]["mean"])
    # the tuned rule, or the probe collector where the incumbent rule kept it
    assert set(entry["acted"]) - {"probe"} <= {tuning["overrides"]["adapt_act"]}
    assert set(entry["acted_shares"]) == set(entry["acted"])
    assert sum(entry["acted_shares"].values()) == pytest.approx(1.0)
