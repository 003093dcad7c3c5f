"""The quality gate: its rule, a forced failure retrained with real PPO, and a whole small
collection with snapshots and the gate against a real server."""

from __future__ import annotations

import dataclasses

import pytest
from rich.console import Console

from benchmarks.collector_returns import dataset_policies
from benchmarks.collector_returns import table as returns_table
from client.collect.executors import LocalExecutor
from client.collect.gate import failing_collectors, gate_threshold
from client.collect.presets import Preset, get_preset
from client.collect.runner import (
    CollectionPlan,
    Collector,
    CollectProgress,
    CollectReport,
    apply_gate,
    collect,
    collector_table,
)
from client.collect.seeds import COLLECTOR, derive_seed
from client.collect.units import CollectorResult
from shared.domains import get_domain

DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)
# Two PPO updates of spaceship's 256 x 32 rollouts per collector.
TINY = Preset(
    "tiny-gate",
    "tests",
    ppo_steps=dict.fromkeys(get_preset("smoke").ppo_steps, 16384),
    episodes_per_pair=1,
    eval_episodes=2,
)


def test_the_rule_is_half_the_others_median_improvement() -> None:
    improvements = {0: 10.0, 1: 9.0, 2: 4.0, 3: 11.0, 4: 10.5}
    assert failing_collectors(improvements) == [2]  # 4 < 0.5 x median(10, 9, 11, 10.5) = 5.1
    assert gate_threshold(improvements, 2) == pytest.approx(5.125)
    assert failing_collectors(improvements, fraction=0.8) == [2]
    assert failing_collectors(improvements, fraction=1.0) == [1, 2]
    assert failing_collectors({0: 5.0}) == []  # nothing to compare with
    assert failing_collectors({0: -3.0, 1: -1.0, 2: -2.0}) == []  # no positive yardstick
    assert gate_threshold({0: -3.0, 1: -1.0}, 0) is None


def _result(variant: int, own: float, random: float) -> CollectorResult:
    stats = {"return_mean": own, "random_return_mean": random, "training_steps": 0}
    return CollectorResult(DOMAIN, variant, b"", {}, stats)


def test_stored_oracles_that_start_from_train_collectors_are_no_yardstick() -> None:
    """A rerun that finds such oracles stored judges the train collectors as the first run
    did, without them (they trained after the gate): here their large improvements would
    fail every train collector."""
    plan = CollectionPlan(
        DOMAIN, dataclasses.replace(TINY, oracle_start="best-train"), "gate-oracles"
    )
    report = CollectReport(plan.dataset)
    for variant in SPEC.test_variants:
        stats = {"return_mean": 100.0, "random_return_mean": 0.0}
        report.collectors[variant] = Collector(variant, variant + 100, {}, stats)
    results = {v: _result(v, 0.9 + 0.01 * v, 0.0) for v in SPEC.train_variants}
    with LocalExecutor(workers=1) as pool, CollectProgress(enabled=False) as progress:
        assert apply_gate(plan, pool, progress, report, dict(results)) == results
    assert report.gate == []


@pytest.mark.slow
def test_a_forced_failure_is_retrained_once_with_the_next_seed_and_the_better_kept() -> None:
    plan = CollectionPlan(DOMAIN, TINY, "gate-unit", seed=4)
    results = {
        0: _result(0, 0.9, 0.0),
        1: _result(1, 0.8, 0.0),
        2: _result(2, 0.85, 0.0),
        3: _result(3, -5.0, 0.0),
    }  # far below: fails whatever PPO gives
    report = CollectReport(plan.dataset)
    with LocalExecutor(workers=1) as pool, CollectProgress(enabled=False) as progress:
        kept = apply_gate(plan, pool, progress, report, dict(results))
    assert [d.variant for d in report.gate] == [3]
    decision = report.gate[0]
    assert decision.first_return == -5.0 and decision.kept_attempt == 1
    assert decision.threshold == pytest.approx(0.5 * 0.85)
    retrained = kept[3]
    assert retrained.stats["attempt"] == 1
    assert retrained.stats["ppo_seed"] == derive_seed(4, COLLECTOR, 3, 1)
    assert retrained.stats["ppo_seed"] != derive_seed(4, COLLECTOR, 3)
    assert decision.retrain_return == retrained.stats["return_mean"] >= 0.0
    assert retrained.stats["gate"]["failed"] and retrained.stats["gate"]["kept_attempt"] == 1
    assert all(kept[v] is results[v] for v in (0, 1, 2))  # the others stay as they were
    # Gate off: nothing is judged.
    off = CollectionPlan(DOMAIN, dataclasses.replace(TINY, gate_fraction=0.0), "gate-off")
    with LocalExecutor(workers=1) as pool, CollectProgress(enabled=False) as progress:
        assert apply_gate(off, pool, progress, CollectReport("x"), dict(results)) == results


@pytest.mark.slow
def test_snapshots_and_gate_in_a_whole_collection(live_server) -> None:
    """Every train collector goes up with one snapshot (role and variant explicit), both
    are rolled out in every train variant, the gate's retrainings are reported, and a rerun
    adds nothing."""
    preset = dataclasses.replace(TINY, snapshots=1, gate_fraction=1.0)  # about half fail
    plan = CollectionPlan(DOMAIN, preset, "gate-snapshots", seed=0)
    client = live_server.client()
    with LocalExecutor(workers=2) as pool, CollectProgress(enabled=False) as progress:
        report = collect(client, plan, pool, progress)
    assert report.ok, report.failures
    train = SPEC.train_variants
    policies = {
        p["name"]: p
        for p in client.list_policies(DOMAIN)
        if p["name"].startswith("gate-snapshots/")
    }
    assert len(policies) == len(SPEC.variants) + len(train)
    for variant in train:
        snapshot = policies[f"gate-snapshots/collector-v{variant}-s1"]
        assert snapshot["variant"] == variant
        stats = snapshot["stats"]
        assert (stats["role"], stats["variant"], stats["snapshot"]) == ("snapshot", variant, 1)
        assert stats["training_steps"] == 8192  # after the first of two updates
        assert policies[f"gate-snapshots/collector-v{variant}"]["stats"]["role"] == "collector"
    for variant in SPEC.test_variants:  # oracles keep no snapshots
        assert f"gate-snapshots/collector-v{variant}-s1" not in policies
    pairs = {
        (p["variant"], p["policy"]): p["episodes"]
        for p in client.dataset_summary(plan.dataset)["pairs"]
    }
    rolled = {
        policies[f"gate-snapshots/collector-v{c}{s}"]["id"] for c in train for s in ("", "-s1")
    }
    assert set(pairs) == {(v, pid) for v in train for pid in rolled}
    assert set(pairs.values()) == {1}
    # The gate judged the first attempts; which it failed follows from the rule.
    retrained = {d.variant: d for d in report.gate}
    first = {
        v: (retrained[v].first_return - retrained[v].random_return)
        if v in retrained
        else c.stats["return_mean"] - c.stats["random_return_mean"]
        for v, c in report.collectors.items()
    }
    assert sorted(retrained) == failing_collectors(first, preset.gate_fraction) != []
    for variant, decision in retrained.items():
        stats = policies[f"gate-snapshots/collector-v{variant}"]["stats"]
        assert stats["gate"]["kept_attempt"] == decision.kept_attempt
        assert stats.get("attempt", 0) == decision.kept_attempt
    # benchmarks/collector_returns.py keeps collectors and snapshots apart by name and role.
    by_role = dataset_policies(client, plan.dataset, DOMAIN)
    assert len(by_role["collector"]) == len(SPEC.variants)
    assert len(by_role["snapshot"]) == len(train)
    markdown = returns_table(client, plan.dataset)
    assert "| s1 | 8,192 |" in markdown and "retrained (first" in markdown
    console = Console(record=True, width=200)
    console.print(collector_table(plan, report))
    text = console.export_text()
    assert "retrained, kept attempt" in text and text.count("\n") >= len(SPEC.variants)
    with LocalExecutor(workers=2) as pool, CollectProgress(enabled=False) as progress:
        again = collect(client, plan, pool, progress)
    assert again.collectors_trained == [] and again.pairs_collected == []
    assert len(again.pairs_skipped) == len(train) * 2 * len(train) and again.gate == []
    assert len(again.snapshots) == len(train)
