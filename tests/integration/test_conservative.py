"""pandr-c end to end: leave-variants-out tuning (`client tune`) that never touches a test
variant, and `client run`'s fallback to the V-ranked collector and its incumbent rule (the probe
collector kept unless switching is predicted to beat it with confidence)."""

from __future__ import annotations

import json
from dataclasses import fields

import numpy as np
import pytest

from client.adaptation import RunOptions, choose_policy, fetch_decoder
from client.tuning import (
    GRID,
    NEAREST,
    PICK_ONLY,
    PROBE_ONLY,
    PROBES,
    ROLLOUT,
    SMALL_GRID,
    AdaptSettings,
    choose,
    grid_for,
    validation_folds,
    validation_variants,
)
from shared.domains import get_domain, make_env
from tests.integration.conftest import DOMAIN, invoke_client

pytestmark = pytest.mark.slow

SPEC = get_domain(DOMAIN)


def run_report(live_server, model: int, variant: int, *options: str) -> dict:
    """`client run --json` on a test variant with 2 episodes; its report."""
    done = invoke_client(
        "run",
        "--domain",
        DOMAIN,
        "--variant",
        str(variant),
        "--model",
        str(model),
        "--episodes",
        "2",
        *options,
        "--server",
        live_server.url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout)


def test_the_grid_offers_no_adaptation_then_picking_then_switching_then_ascent() -> None:
    assert GRID[0] == PROBE_ONLY and GRID[0].act == "probe"
    assert GRID[1] == PICK_ONLY and GRID[1].steps == 0 and GRID[1].act == "decoded"
    assert GRID[2] == NEAREST and GRID[2].steps == 0 and GRID[2].act == "nearest"
    assert GRID[3] == ROLLOUT and GRID[3].steps == 0 and GRID[3].act == "rollout"
    switching = [s for s in GRID if s.act == "switching"]
    assert switching == list(GRID[4 : 4 + len(switching)])
    assert {s.pool for s in switching} >= {2, 3} and all(s.steps == 0 for s in switching)
    assert len(set(GRID)) == len(GRID)
    assert set(GRID[-1].overrides()) == {
        "adapt_kappa",
        "adapt_radius",
        "adapt_steps",
        "adapt_lr",
        "adapt_act",
        "adapt_pool",
        "adapt_mixture_embedding",
    }


def test_only_a_world_model_algorithm_is_tuned_on_rollouts() -> None:
    assert ROLLOUT in grid_for(GRID, "pandr-cm") and grid_for(GRID, "pandr-cm") == GRID
    for grid in (GRID, SMALL_GRID):
        without = grid_for(grid, "pandr-c")
        assert ROLLOUT not in without and len(without) == len(grid) - 1
        assert [s for s in grid if s != ROLLOUT] == list(without)


def rows(*returns: list[float]) -> list[dict]:
    return [{"returns": r, "mean_return": float(np.mean(r))} for r in returns]


def test_choose_keeps_the_most_conservative_setting_within_one_standard_error() -> None:
    grid = GRID[:3]
    # the third is best by 0.01 on average, but its paired gap over the first varies
    # more than that: the first (pick only) is kept
    noisy = rows([0.5, 0.6, 0.7, 0.8], [0.3, 0.3, 0.3, 0.3], [0.6, 0.5, 0.8, 0.74])
    assert choose(noisy, grid) == grid[0]
    # a gain of 0.1 in every case is far beyond its (zero) spread: the third is chosen
    clear = rows([0.5, 0.6, 0.7, 0.8], [0.3, 0.3, 0.3, 0.3], [0.6, 0.7, 0.8, 0.9])
    assert choose(clear, grid) == grid[2]
    # the second is within one error of the best, the first is not: the second
    middle = rows([0.1, 0.1, 0.1, 0.1], [0.55, 0.75, 0.78, 0.88], [0.6, 0.7, 0.8, 0.9])
    assert choose(middle, grid) == grid[1]
    # one case: no spread to judge by, the best mean wins (the earliest among ties)
    assert choose(rows([0.2], [0.4], [0.4]), grid) == grid[1]
    # the second's gap to the best is noisy enough to pass, but its mean is below the
    # first's, whose steady gap does not pass: neither is chosen, the best is
    dominated = rows([0.5, 0.5, 0.5, 0.5], [0.8, 0.1, 0.8, 0.1], [0.6, 0.6, 0.6, 0.6])
    assert choose(dominated[1:], grid[1:]) == grid[1]  # alone, the noisy one passes
    assert choose(dominated, grid) == grid[2]


def test_validation_variants_are_train_variants_only() -> None:
    for name in ("spaceship-charge", "swimmer-fluid", "ant-wind", "halfcheetah-mass"):
        spec = get_domain(name)
        held = validation_variants(name)
        assert held and set(held) <= set(spec.train_variants)
        assert not set(held) & set(spec.test_variants)
        assert len(held) < len(spec.train_variants)


def test_validation_folds_are_disjoint_blocks_from_the_grids_ends() -> None:
    for name in ("spaceship-charge", "swimmer-fluid", "ant-wind", "halfcheetah-mass"):
        train = sorted(get_domain(name).train_variants)
        folds = validation_folds(name)
        assert len(folds) == 3
        assert folds[0][-1] == train[-1] and folds[1][0] == train[0]  # the two ends first
        for block in folds:
            start = train.index(block[0])
            assert block == train[start : start + len(block)]  # contiguous in the grid
            assert len(block) == max(1, round(len(train) * 0.2))
        flat = [v for block in folds for v in block]
        assert len(flat) == len(set(flat)) and flat == validation_variants(name)
    assert validation_folds("spaceship-charge") == [[12, 13, 14], [0, 1, 2], [6, 7, 8]]
    assert validation_folds("halfcheetah-mass", folds=1) == [[6, 7]]


def test_tune_chooses_on_held_out_train_variants_and_records_it(live_server, smoke_dataset) -> None:
    done = invoke_client(
        "tune",
        "--domain",
        DOMAIN,
        "--dataset",
        smoke_dataset,
        "--preset",
        "smoke",
        "--episodes",
        "1",
        "--folds",
        "2",
        # one setting per acting rule: the full grid runs the same code 15 times longer
        "--grid",
        "small",
        "--config",
        '{"value_heads": 3}',
        "--server",
        live_server.url,
        "--json",
    )
    assert done.returncode == 0, done.stderr
    result = json.loads(done.stdout)
    held = result["validation_variants"]
    assert held == validation_variants(DOMAIN, folds=2)
    api = live_server.client()
    assert [fold["variants"] for fold in result["folds"]] == validation_folds(DOMAIN, folds=2)
    for fold in result["folds"]:
        validation = api.get_model(fold["model"])
        train_config = validation["config"]["train_config"]
        assert train_config["exclude_variants"] == fold["variants"]
        assert train_config["value_heads"] == 3  # --config reaches every model
        assert not set(validation["config"]["variant_ids"]) & set(fold["variants"])
        trained_there = {
            p["id"]
            for p in api.list_policies(DOMAIN)
            if p["name"].startswith(f"{smoke_dataset}/collector-v")
            and p["variant"] in fold["variants"]
        }
        assert set(train_config["exclude_policies"]) == trained_there
        assert fold["excluded_policies"] == train_config["exclude_policies"]
        assert not set(validation["config"]["policy_ids"]) & trained_there
    scored = [{f.name: row[f.name] for f in fields(AdaptSettings)} for row in result["scores"]]
    assert [AdaptSettings(**row) for row in scored] == list(grid_for(SMALL_GRID, "pandr-c"))
    assert all(len(row["returns"]) == len(held) * PROBES for row in result["scores"])
    chosen = result["chosen"]
    assert AdaptSettings(**chosen) == choose(result["scores"], grid_for(SMALL_GRID, "pandr-c"))
    final = api.get_model(result["final_model"])
    config = final["config"]["train_config"]
    assert config["tuned_on"] == held and config["exclude_variants"] == []
    assert config["value_heads"] == 3
    assert (
        config["adapt_kappa"],
        config["adapt_radius"],
        config["adapt_steps"],
        config["adapt_lr"],
        config["adapt_act"],
        config["adapt_pool"],
    ) == (
        chosen["kappa"],
        chosen["radius"],
        chosen["steps"],
        chosen["lr"],
        chosen["act"],
        chosen["pool"],
    )
    assert set(final["config"]["variant_ids"]) == set(SPEC.train_variants)


def test_fallback_acts_with_the_ranked_collector_unless_the_gain_is_confident(
    live_server, smoke_models
) -> None:
    api = live_server.client()
    model = api.get_model(smoke_models["pandr-c"]["model"])
    variant = SPEC.test_variants[0]

    def make():
        return make_env(DOMAIN, variant)

    states = np.array([make().reset(seed=s)[0] for s in range(2)])
    decoder = fetch_decoder(api, model)
    options = RunOptions(select="predicted")
    # kappa 100: no lower bound beats the ranked collector; kappa 0, a wide region and
    # big steps: the mean rises above it
    cautious = api.adapt(model["id"], states, z_e=[0.0] * 8, kappa=100.0, steps=10)
    assert cautious["gain_confident"] is False and cautious["predicted_std"] >= 0
    choice = choose_policy(api, make, decoder, cautious, options)
    assert choice.acted_with == "collector"
    assert choice.acting_policy == cautious["ranked"]["policy"]
    assert cautious["ranked"]["policy"] in {p["policy"] for p in cautious["policies"]}
    bold = api.adapt(model["id"], states, z_e=[0.0] * 8, kappa=0.0, radius=5.0, lr=1.0, steps=50)
    if bold["gain_confident"]:
        assert choose_policy(api, make, decoder, bold, options).acted_with == "decoded"
    online = choose_policy(api, make, decoder, cautious, RunOptions(select="online"))
    assert online.extra_episodes == len(cautious["candidates"]) + 1


def test_client_run_keeps_the_probe_collector_unless_switching_is_confident(
    live_server, smoke_models
) -> None:
    model = smoke_models["pandr-c"]["model"]
    report = run_report(live_server, model, SPEC.test_variants[1])
    rule = report["incumbent"]
    assert rule["policy"] == report["probe_policy"] and rule["kappa"] == 1.0
    bound = rule["gain"] - rule["kappa"] * rule["gain_std"]
    noise = 1e-6 * max(1.0, abs(rule["predicted_value"]))  # shared.value.GAIN_TOLERANCE
    assert bound > noise if rule["confident"] else bound <= noise
    if rule["confident"]:
        assert report["acted_with"] in {"decoded", "collector"}
    else:
        assert report["acted_with"] == "probe"
        assert report["acting_policy"] == report["probe_policy"]
        assert report["adapted_returns"] == report["probe_returns"]  # same policy and seeds


def test_client_run_says_what_it_acted_with(live_server, smoke_models) -> None:
    model = smoke_models["pandr-c"]["model"]
    report = run_report(live_server, model, SPEC.test_variants[1], "--baselines", "--always-switch")
    assert report["incumbent"] is None
    assert report["acted_with"] in {"decoded", "collector"}
    assert (report["acted_with"] == "collector") == (not report["gain_confident"])
    if report["acted_with"] == "collector":
        assert report["acting_policy"] == report["ranked_policy"]
    baselines = report["baselines"]
    returns = list(baselines["collectors"].values())
    assert len(returns) == len(SPEC.train_variants)
    assert baselines["perfect_pick"] == max(returns)
    assert np.isclose(baselines["blind_mean"], np.mean(returns))


def test_client_run_checks_its_choice_against_the_probe_collector(
    live_server, smoke_models
) -> None:
    options = ("--always-switch", "--verify", "1", "--baselines")
    report = run_report(
        live_server, smoke_models["pandr-c"]["model"], SPEC.test_variants[1], *options
    )
    check = report["verification"]
    assert check is not None and check["chosen"] in {"decoded", "collector"}
    assert check["episodes"] == 1 and report["extra_episodes"] == 2
    assert check["switched"] == (check["chosen_return"] > check["probe_return"])
    if check["switched"]:
        assert report["acted_with"] == check["chosen"]
        assert check["unchecked_return"] == report["adapted_return"]
    else:
        assert report["acted_with"] == "probe"
        assert report["acting_policy"] == report["probe_policy"]
        assert report["adapted_returns"] == report["probe_returns"]


def test_client_run_switches_among_the_top_collectors(live_server, smoke_models) -> None:
    api = live_server.client()
    model = smoke_models["pandr-c"]["model"]
    report = run_report(
        live_server,
        model,
        SPEC.test_variants[0],
        "--act",
        "switching",
        "--pool",
        "3",
        "--always-switch",
    )
    assert report["acted_with"] == "switching" and report["extra_episodes"] == 0
    shares = report["switch_shares"]
    assert shares and sum(shares.values()) == pytest.approx(1.0)
    # at most the pool's three members acted, all of them training collectors
    assert report["ranked_policy"] is not None and len(shares) <= 3
    trained = set(api.get_model(model)["config"]["policy_ids"])
    assert {int(k) for k in shares} <= trained


def test_client_run_without_adaptation_acts_with_the_probe_collector(
    live_server, smoke_models
) -> None:
    model = smoke_models["pandr-c"]["model"]
    report = run_report(live_server, model, SPEC.test_variants[2], "--act", "probe")
    assert report["acted_with"] == "probe" and report["acting_policy"] == report["probe_policy"]
    # the same policy on the same reset seeds
    assert report["adapted_returns"] == report["probe_returns"]


def test_client_run_acts_with_the_nearest_variants_collector(live_server, smoke_models) -> None:
    api = live_server.client()
    model = smoke_models["pandr-c"]["model"]
    report = run_report(
        live_server, model, SPEC.test_variants[1], "--act", "nearest", "--always-switch"
    )
    assert report["acted_with"] == "nearest" and report["extra_episodes"] == 0
    # the collector trained on the first of /infer-context's nearest variants that has one
    homes = {
        row["variant"]: row["id"]
        for row in api.list_policies(DOMAIN)
        if row["id"] in set(api.get_model(model)["config"]["policy_ids"])
        and (row.get("stats") or {}).get("role") == "collector"
    }
    nearest = next(row["variant"] for row in report["nearest"] if row["variant"] in homes)
    assert report["acting_policy"] == homes[nearest]


def test_client_run_acts_with_the_mixture_the_ascent_chose(live_server, smoke_models) -> None:
    api = live_server.client()
    model = smoke_models["pandr-c"]["model"]
    variant = SPEC.test_variants[3]
    report = run_report(
        live_server,
        model,
        variant,
        "--act",
        "mixture",
        "--pool",
        "3",
        "--steps",
        "20",
        "--always-switch",
    )
    assert report["acted_with"] in {"mixture", "collector"} and report["extra_episodes"] == 0
    assert (report["acted_with"] == "collector") == (not report["gain_confident"])
    trained = set(api.get_model(model)["config"]["policy_ids"])
    if report["acted_with"] == "mixture":
        mixture = report["mixture"]
        assert set(mixture["policies"]) <= trained and len(mixture["policies"]) <= 3
        assert sum(mixture["weights"]) == pytest.approx(1.0)
    # the answer of /adapt for the same request: every candidate a mixture of the top 3
    states = np.array([make_env(DOMAIN, variant).reset(seed=s)[0] for s in range(2)])
    answer = api.adapt(
        model, states, z_e=[0.0] * 8, steps=20, act="mixture", pool=3, record_every=1
    )
    assert all(set(c["mixture"]["policies"]) <= trained for c in answer["candidates"])
    assert answer["candidates"][0]["step"] == 0
    assert len(answer["candidates"][0]["mixture"]["policies"]) == 1  # a collector itself
    assert answer["mixture"] == next(
        c["mixture"] for c in answer["candidates"] if c["step"] == answer["step"]
    )


def test_a_pandr_ce_model_serves_and_acts_like_any_model(live_server, smoke_models) -> None:
    """pandr-ce's combined model through the real server: its embeddings are the members'
    concatenated, its value file holds every member's heads, and client run switches and
    mixes with it as with a pandr-c model."""
    api = live_server.client()
    model = smoke_models["pandr-ce"]["model"]
    config = api.get_model(model)["config"]
    members = config["train_config"]["model_members"]
    assert config["spec"]["members"] == members == 3
    single = api.get_model(smoke_models["pandr-c"]["model"])["config"]["spec"]
    assert config["spec"]["value_heads"] == members * single["value_heads"]
    assert config["spec"]["policy_dim"] == members * single["policy_dim"]
    switching = run_report(
        live_server, model, SPEC.test_variants[1], "--act", "switching", "--always-switch"
    )
    assert switching["acted_with"] == "switching" and switching["extra_episodes"] == 0
    mixture = run_report(
        live_server, model, SPEC.test_variants[1], "--act", "mixture", "--steps", "10"
    )
    assert mixture["acted_with"] in {"mixture", "collector", "probe"}
    assert len(mixture["adapted_returns"]) == 2


def test_a_pandr_cm_model_acts_with_the_collector_its_world_model_picks(
    live_server, smoke_models
) -> None:
    """pandr-cm through the real server: client run sends the probe's context to /adapt,
    the world model of the probe's variant ranks the collectors, and the client acts with
    the own policy of the one it predicts best."""
    api = live_server.client()
    model = smoke_models["pandr-cm"]["model"]
    config = api.get_model(model)["config"]
    assert config["spec"]["world_model_members"] == config["train_config"]["world_model_members"]
    report = run_report(
        live_server, model, SPEC.test_variants[1], "--act", "rollout", "--always-switch"
    )
    assert report["acted_with"] == "rollout" and report["extra_episodes"] == 0
    assert report["acting_policy"] in set(config["policy_ids"])
    assert len(report["adapted_returns"]) == 2
    # a pandr-c model has no world model to roll out in: the server refuses, naming it
    plain = invoke_client(
        "run",
        "--domain",
        DOMAIN,
        "--variant",
        str(SPEC.test_variants[1]),
        "--model",
        str(smoke_models["pandr-c"]["model"]),
        "--act",
        "rollout",
        "--server",
        live_server.url,
    )
    assert plain.returncode != 0 and "world model" in plain.stdout + plain.stderr
