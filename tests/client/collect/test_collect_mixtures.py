"""Mixtures of train collectors in the offline data: the seeded specs, the preset's
budget, a whole small collection against a real server, and validation leaving out every
mixture that knows a held-out variant."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from rich.console import Console

from benchmarks.collector_returns import table as returns_table
from client.collect.executors import LocalExecutor
from client.collect.mixtures import INDEX_BASE, WEIGHTS, mixture_specs
from client.collect.oracle import best_start
from client.collect.presets import get_preset
from client.collect.rollout import run_episodes
from client.collect.runner import CollectionPlan, CollectProgress, collect, collector_table
from client.collect.seeds import episode_seed
from client.tuning import held_out_collectors
from shared.domains import DOMAINS, get_domain
from shared.policy import ActorMixture, actor_from_safetensors

DOMAIN = "spaceship-charge"
SPEC = get_domain(DOMAIN)


def test_specs_are_distinct_seeded_pairs_of_train_variants() -> None:
    specs = mixture_specs(SPEC.train_variants, 45, seed=0)
    assert specs == mixture_specs(SPEC.train_variants, 45, seed=0)
    assert specs != mixture_specs(SPEC.train_variants, 45, seed=1)
    pairs = [s.members for s in specs]
    assert len(set(pairs)) == 45  # 105 pairs available: none twice
    for spec in specs:
        a, b = spec.members
        assert a < b and {a, b} <= set(SPEC.train_variants)
        assert spec.weight in WEIGHTS and sum(spec.weights) == pytest.approx(1.0)
        assert spec.policy_index == INDEX_BASE + spec.index > len(SPEC.variants)
    assert len(mixture_specs([0, 1, 2], 5, seed=0)) == 5  # 3 pairs, cycled
    assert mixture_specs(SPEC.train_variants, 0, seed=0) == []


def test_bench_mixtures_keeps_bench_collectors_and_its_episode_budget() -> None:
    bench, mixed = get_preset("bench"), get_preset("bench-mixtures")
    assert mixed.ppo_steps == bench.ppo_steps and mixed.mixtures == 45
    for spec in DOMAINS.values():
        if len(spec.train_variants) != 15:
            continue
        train = len(spec.train_variants)
        assert (train + mixed.mixtures) * train * mixed.episodes_per_pair == (
            train * train * bench.episodes_per_pair
        )


@pytest.mark.slow
def test_mixtures_and_oracles_in_a_whole_collection(live_server) -> None:
    """Mixtures go up and are rolled out like collectors; the oracles train after the train
    collectors, from the best of them on their variant (client/collect/oracle.py)."""
    preset = dataclasses.replace(
        get_preset("smoke"),
        name="tiny-mixtures",
        episodes_per_pair=1,
        mixtures=3,
        oracle_start="best-train",
    )
    plan = CollectionPlan(DOMAIN, preset, "mix-data", seed=0)
    client = live_server.client()
    with LocalExecutor(workers=2) as pool, CollectProgress(enabled=False) as progress:
        report = collect(client, plan, pool, progress)
    assert report.ok, report.failures
    policies = {
        p["name"]: p for p in client.list_policies(DOMAIN) if p["name"].startswith("mix-data/")
    }
    mixtures = [policies[f"mix-data/mixture-{k}"] for k in range(3)]
    collectors = {v.id: policies[f"mix-data/collector-v{v.id}"] for v in SPEC.variants}
    for spec, row in zip(plan.mixtures, mixtures, strict=True):
        stats = row["stats"]
        assert stats["role"] == "mixture" and stats["members"] == list(spec.members)
        assert stats["member_policies"] == [collectors[v]["id"] for v in spec.members]
        assert row["variant"] is None
    pairs = {
        (p["variant"], p["policy"]): p["episodes"]
        for p in client.dataset_summary(plan.dataset)["pairs"]
    }
    for variant in SPEC.test_variants:
        stats = collectors[variant]["stats"]
        candidates = {int(v): r for v, r in stats["start"]["candidates"].items()}
        assert sorted(candidates) == SPEC.train_variants
        assert stats["start"]["variant"] == best_start(candidates)
        assert stats["return_mean"] >= max(candidates.values())  # never below its start
        assert "start" not in collectors[SPEC.train_variants[0]]["stats"]
    console = Console(record=True, width=220)
    console.print(collector_table(plan, report))
    text = console.export_text()
    assert text.count("; fine-tuned") == text.count("not gated") == len(SPEC.test_variants)
    assert returns_table(client, plan.dataset).count("; fine-tuned") == len(SPEC.test_variants)
    rolled = {collectors[v]["id"] for v in SPEC.train_variants} | {m["id"] for m in mixtures}
    assert set(pairs) == {(v, pid) for v in SPEC.train_variants for pid in rolled}
    # a stored mixture episode is what the mixture of its members' actors does
    spec, row = plan.mixtures[0], mixtures[0]
    actor = actor_from_safetensors(client.get_policy_weights(row["id"]), row["architecture"])
    assert isinstance(actor, ActorMixture)
    variant = SPEC.train_variants[0]
    stored = [e for e in client.iter_episodes(plan.dataset, variant=variant, policy=row["id"])]
    episode = client.get_episode(stored[0]["id"])
    seed = episode_seed(plan.seed, variant, spec.policy_index, 0)
    again = run_episodes(DOMAIN, variant, actor, [seed], policy_id=row["id"])[0]
    np.testing.assert_allclose(np.asarray(episode["actions"]), again["actions"], atol=1e-6)
    # a rerun adds nothing
    with LocalExecutor(workers=1) as pool, CollectProgress(enabled=False) as progress:
        rerun = collect(client, plan, pool, progress)
    assert rerun.ok and not rerun.pairs_collected and len(rerun.mixtures) == 3
    # validation without a block leaves out its collectors and every mixture mixing one
    block = [spec.members[0]]
    held = set(held_out_collectors(client, DOMAIN, plan.dataset, block))
    assert collectors[block[0]]["id"] in held
    for s, m in zip(plan.mixtures, mixtures, strict=True):
        assert (m["id"] in held) == (block[0] in s.members)
    assert not held & {collectors[v]["id"] for v in SPEC.train_variants if v not in block}
